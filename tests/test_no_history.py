"""The product speaks of the product: no file in src/, docs/ or the README tells development history.

Comments, docstrings and documents say what a thing does, its units, the source of a value and why a choice
is made, in the present tense. They do not tell how a number was found: no "session 12", no "before the
fix", no "measured and not taken", no dates of work. A measurement that justifies a departure from the
papers belongs in docs/decisions.md, stated as a fact with its conditions.

FLEXASM_HISTORY_ROOT (optional) points the scan at another checkout, e.g. to show that it finds the phrases.
"""

import os
import re
from pathlib import Path

ROOT = Path(os.environ.get("FLEXASM_HISTORY_ROOT") or Path(__file__).resolve().parents[1])

# (what it catches, regex). Word boundaries keep identifiers out: `\bsession\b` matches neither
# `sessionmaker` nor `session_id`.
PATTERNS = [
    ("session number", re.compile(r"\bsessions?\s+\d+", re.IGNORECASE)),
    ("before the fix", re.compile(r"\bbefore the fix\b", re.IGNORECASE)),
    ("after the fix", re.compile(r"\bafter the fix\b", re.IGNORECASE)),
    ("measured and not taken", re.compile(r"\bmeasured and not taken\b", re.IGNORECASE)),
    ("date of work", re.compile(r"\b20\d\d-\d\d-\d\d\b")),
    # Lower case only, so that a class such as SQLAlchemy's `Session` stays allowed.
    ("session", re.compile(r"\bsessions?\b")),
]

# (path relative to ROOT, label of the pattern, why the hit is a product use). Keep it short and explicit.
ALLOWED: list[tuple[str, str, str]] = []


def scanned_files(root: Path) -> list[Path]:
    files = sorted((root / "src").rglob("*.py"))
    for ext in ("*.md", "*.yaml", "*.yml"):
        files += sorted((root / "docs").rglob(ext))
    if (root / "README.md").is_file():
        files.append(root / "README.md")
    return [f for f in files if f.is_file()]


def history_hits(root: Path) -> list[str]:
    """'path:line: label: text' for every line of a scanned file that matches a pattern (allow-list aside)."""
    allowed = {(path, label) for path, label, _ in ALLOWED}
    hits = []
    for f in scanned_files(root):
        rel = f.relative_to(root).as_posix()
        for i, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
            for label, rx in PATTERNS:
                if rx.search(line) and (rel, label) not in allowed:
                    hits.append(f"{rel}:{i}: {label}: {line.strip()[:120]}")
                    break
    return hits


def test_the_patterns_catch_history_and_spare_identifiers():
    def caught(text):
        return [label for label, rx in PATTERNS if rx.search(text)]

    assert caught("measured (session 7, realtime): 9/25 against 5/25")
    assert caught("in every session before")
    assert caught("Session 27 notes") and caught("sessions 1-13")
    assert caught("Before the fix the arm stalled") and caught("after the fix, 25/25")
    assert caught("measured and not taken") and caught("dated 2024-05-17")
    assert caught("see docs/notes/session-15.md")
    assert not caught("from sqlalchemy.orm import Session, sessionmaker")
    assert not caught("session_id = uuid4()")
    assert not caught("the measured pose of D, 1 kHz physics, 33 Hz measurements")


def test_the_scan_reports_every_offending_line(tmp_path):
    (tmp_path / "src" / "pkg").mkdir(parents=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "src" / "pkg" / "a.py").write_text("x = 1  # m\n# tuned in session 12\ny = 2  # before the fix: 3\n")
    (tmp_path / "docs" / "b.md").write_text("# Results\n\nMeasured on 2025-01-31.\n")
    (tmp_path / "docs" / "c.yaml").write_text("depth_mm: 60  # the hole's depth\n")
    (tmp_path / "README.md").write_text("A session of work.\n")
    hits = history_hits(tmp_path)
    assert [h.split(": ")[0] for h in hits] == ["src/pkg/a.py:2", "src/pkg/a.py:3", "docs/b.md:3", "README.md:1"]


def test_no_development_history_in_src_docs_or_readme():
    hits = history_hits(ROOT)
    assert not hits, (
        f"{len(hits)} lines tell development history (say what and why, in the present tense; measurements "
        "that justify a decision go to docs/decisions.md):\n" + "\n".join(hits)
    )
