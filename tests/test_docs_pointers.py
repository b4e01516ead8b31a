"""Every pointer from the code into docs/decisions.md names an entry that exists there."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POINTER = re.compile(r'docs/decisions\.md,?\s*"([^"]+)"')


def _headings() -> set[str]:
    return {line[3:].strip() for line in (ROOT / "docs" / "decisions.md").read_text().splitlines()
            if line.startswith("## ")}


def _pointers() -> list[tuple[str, str]]:
    out = []
    for path in sorted((ROOT / "src").rglob("*.py")):
        # A pointer may wrap over comment lines: join them first.
        flat = re.sub(r"\s*\n\s*#?\s*", " ", path.read_text())
        out += [(str(path.relative_to(ROOT)), m.group(1).strip()) for m in POINTER.finditer(flat)]
    return out


def test_the_code_points_into_decisions_md():
    assert len(_pointers()) >= 10  # the scan finds the pointers at all


def test_every_pointer_names_an_entry():
    headings = _headings()
    missing = [f"{path}: {name!r}" for path, name in _pointers() if name not in headings]
    assert not missing, "pointers to entries docs/decisions.md lacks:\n" + "\n".join(missing)
