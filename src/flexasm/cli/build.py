"""`flexasm validate PRODUCT` and `flexasm build PRODUCT`: a product's plan checked in simulate mode, and built in
the simulated workcell.

`register(app)` adds both commands to the main command line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

def validate_cmd(
    product: str = typer.Argument(..., help="product file (YAML/JSON) or the name of a shipped example"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    max_replans: int = typer.Option(8, "--max-replans", min=0, max=50,
                                    help="how often a refused step may go back to the planner"),
    seed: int = typer.Option(0, help="seed of the motion planner"),
):
    """Validate a product's plan in simulate mode: every task's skills on the workcell as believed (collision-free
    transfers, reachability, predicted times); a refused step goes back to the planner, which proposes the next
    sequence."""
    from flexasm.experiments.validate import validate
    from flexasm.planning.spec import load_product

    p = load_product(product)
    v = validate(p, max_replans=max_replans, seed=seed)
    j = v.to_json()
    if as_json:
        print(json.dumps(j))
    else:
        c = Console()
        head = "[bold green]valid[/]" if v.valid else "[bold red]not valid[/]"
        why = f": {v.reason}" if v.reason else ""
        c.print(f"{p.name}: {head} after {v.replans} replans ({v.wall_s:.1f} s){why}")
        for e in j["excluded"]:
            c.print(f"  excluded {' '.join(e['moving'])} onto {' '.join(e['fixed'])}: {e['reason'][:200]}")
        t = Table(title="tasks of the last plan tried (simulate mode)")
        for col in ("step", "task type", "moving", "outcome", "predicted s", "reason"):
            t.add_column(col)
        for row in j["tasks"]:
            t.add_row(str(row["step"]), str(row["task_type"]), " ".join(row["moving"]), row["outcome"],
                      f"{row['predicted_s']:.1f}", row["reason"][:120])
        c.print(t)
    if not v.valid:
        raise typer.Exit(1)


def build_cmd(
    product: str = typer.Argument(..., help="product file (YAML/JSON) or the name of a shipped example"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    seed: int = typer.Option(0, help="seed of the parts' offsets in storage and fixture, and of the motion planner"),
    offset_mm: float = typer.Option(5.0, "--offset-mm", min=0.0, max=20.0,
                                    help="bound of the unknown offsets of the parts in storage and fixture (mm)"),
    db: Optional[str] = typer.Option(None, "--db", help="database URL of the product store (default: none)"),
    out: Optional[Path] = typer.Option(None, "--out", help="report folder: build.json, plan.json, skills.csv, "
                                                          "tasks.png"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing non-empty report folder"),
):
    """Build a product in the simulated build cell: plan, validate in simulate mode, execute every task's skills,
    judge the result by the ground truth. A plan that does not validate is not executed."""
    from flexasm.cli.output import check_output_dir, staged_dir
    from flexasm.experiments.build import build
    from flexasm.experiments.build_report import SkillLog, write_report
    from flexasm.planning.spec import load_product
    from flexasm.world.store import ProductStore

    if out is not None:
        check_output_dir(out, overwrite)  # before the build: a refusal loses nothing and costs nothing
    p = load_product(product)
    store = ProductStore(db) if db else None
    err = Console(stderr=True)

    def show(e):  # the live display: each task and object-level skill as it starts and ends
        kind, path, name, d = e
        if as_json or path.count("/") > 1:
            return
        if kind == "start" and path.count("/") == 1:
            err.print(f"  {path} ...", style="dim")
        elif kind == "end":
            err.print(f"  {path}: {d['outcome']} ({d['duration_s']:.1f} s)")

    log = SkillLog(show)
    r = build(p, seed=seed, offset_max=offset_mm * 1e-3, store=store, on_event=log)
    j = r.to_json()
    if out is not None:
        with staged_dir(out, overwrite) as tmp:
            write_report(r, log, tmp)
    if as_json:
        print(json.dumps(j))
    else:
        c = Console()
        head = "[bold green]built[/]" if r.success else "[bold red]not built[/]"
        c.print(f"{p.name}: {head}; {j['tasks_succeeded']}/{j['tasks']} tasks, {j['execution_time_s']:.0f} s robot "
                f"time, {j['wall_s']:.0f} s wall" + (" [bold red]false success[/]" if r.false_success else ""))
        for f in j["failures"]:
            c.print(f"  step {f['step']}: {f['outcome']}: {f['reason'][:300]}")
        for name, (dp, da) in j["goal_errors"].items():
            off = "" if j["parts_at_goal"][name] else " (off)"
            c.print(f"  {name}: {dp:.2f} mm, {da:.2f} deg from its goal{off}")
    if not r.success:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("validate")(validate_cmd)
    app.command("build")(build_cmd)
