"""`flexasm plan PRODUCT` and `flexasm bench plan`: assembly planning from a product file.

`register(app, bench_app)` adds both commands to the main command line.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from flexasm.errors import InputFileError


def plan_cmd(
    product: str = typer.Argument(..., help="product file (YAML/JSON) or the name of a shipped example"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    graph: Optional[Path] = typer.Option(None, "--graph", help="picture of the AND/OR graph (.png/.svg/.pdf) "
                                                             "or its Graphviz source (.dot)"),
    out: Optional[Path] = typer.Option(None, "--out", help="folder for plan, graph, tree and grasps (JSON)"),
    seed: int = typer.Option(0, help="seed of the priority shuffle (ties between equal parts)"),
):
    """Plan a product: disassembly maps, AND/OR graph, grasps and the chosen assembly sequence."""
    import numpy as np

    from flexasm.planning.planner import plan
    from flexasm.planning.spec import load_product

    p = load_product(product)
    result = plan(p, rng=np.random.default_rng(seed))
    j = result.to_json()
    if out is not None:
        write_outputs(result, out)
    if graph is not None:
        draw_graph(result, graph)
    if as_json:
        print(json.dumps(j))
        return
    c = Console()
    if not result.feasible:
        c.print(f"[bold red]no feasible sequence[/] for {p.name} ({len(p.parts)} parts); blocked parts:")
        for b in result.blocking:
            c.print(f"  {b['part']}: held by {', '.join(b['blocked_by']) or '(no touching part: it is enclosed)'}")
        return
    t = Table(title=f"{p.name}: {len(p.parts)} parts, {j['and_or_nodes']} AND/OR nodes, {j['and_or_edges']} edges, "
                    f"{j['sequences']:,} sequences, planned in {j['planning_time_s']:.2f} s")
    for col in ("step", "moving", "onto", "direction", "tool", "task", "task type (Pub. 1 Fig. 10)"):
        t.add_column(col)
    for s in result.steps:
        onto = " ".join(s.fixed) if len(s.fixed) <= 4 else f"{len(s.fixed)} parts"
        t.add_row(str(s.step), " ".join(s.moving), onto, "(" + ", ".join(f"{v:+.2f}" for v in s.direction) + ")",
                  s.tool, s.task, s.task_type or "unclassified")
    c.print(t)
    c.print(f"reorientations {result.reorientations}, tool changes {result.tool_changes}")


def _tree(result) -> dict:
    names = result.product.names
    by_node = {frozenset(names.index(n) for n in s.moving + s.fixed): s for s in result.steps}

    def node(ids: frozenset) -> dict:
        if len(ids) == 1:
            return {"part": names[next(iter(ids))]}
        s = by_node[ids]
        return {"step": s.step, "task": s.task, "direction": list(s.direction),
                "moving": node(frozenset(names.index(n) for n in s.moving)),
                "fixed": node(frozenset(names.index(n) for n in s.fixed))}

    return node(frozenset(range(len(names)))) if result.steps else {}


def write_outputs(result, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_text(json.dumps(result.to_json(), indent=1))
    (out / "and_or_graph.json").write_text(json.dumps(result.graph.to_json()))
    (out / "and_or_graph.dot").write_text(result.graph.to_dot())
    (out / "assembly_tree.json").write_text(json.dumps(_tree(result), indent=1))
    (out / "grasps.json").write_text(json.dumps([{"step": s.step, "moving": list(s.moving), "tool": s.tool,
                                                  "grasp": s.grasp} for s in result.steps], indent=1))


def draw_graph(result, path: Path) -> None:
    """Graphviz source (.dot), Graphviz's picture where `dot` is installed, else a matplotlib one."""
    dot = result.graph.to_dot()
    if path.suffix == ".dot":
        path.write_text(dot)
        return
    if path.suffix not in (".png", ".svg", ".pdf"):
        raise InputFileError(path, "--graph: the picture is .png, .svg or .pdf, the source .dot")
    exe = shutil.which("dot")
    if exe is not None:
        subprocess.run([exe, f"-T{path.suffix[1:]}", "-o", str(path)], input=dot, text=True, check=True)
        return
    _draw_matplotlib(result, path)


def _draw_matplotlib(result, path: Path) -> None:
    """OR nodes in rows by size (the product on top), AND edges as lines to both sides; the chosen
    tree's joins in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g, names = result.graph, result.product.names
    rows: dict = {}
    for s in sorted(g.nodes, key=sorted):
        rows.setdefault(len(s), []).append(s)
    pos = {}
    for size, nodes in rows.items():
        for k, s in enumerate(nodes):
            pos[s] = ((k + 0.5) / len(nodes), size)
    chosen = {(frozenset(names.index(n) for n in st.moving + st.fixed), frozenset(names.index(n) for n in st.moving))
              for st in result.steps}
    fig, ax = plt.subplots(figsize=(12, 7))
    for s, cuts in g.cuts.items():
        for c in cuts:
            red = (s, c.moving) in chosen
            for side in (c.moving, c.fixed):
                ax.plot([pos[s][0], pos[side][0]], [pos[s][1], pos[side][1]], color="tab:red" if red else "0.8",
                        lw=1.2 if red else 0.3, zorder=2 if red else 1)
    xs, ys = zip(*pos.values())
    ax.scatter(xs, ys, s=6, color="k", zorder=3)
    if len(g.nodes) <= 40:
        for s, (x, y) in pos.items():
            ax.annotate(" ".join(names[i] for i in sorted(s)) if len(s) <= 4 else f"{len(s)} parts", (x, y),
                        fontsize=6, ha="center", va="bottom")
    ax.set_ylabel("parts in the subassembly")
    ax.set_xticks([])
    ax.set_title(f"AND/OR graph of {result.product.name}: {len(g.nodes)} nodes, {g.n_edges} edges "
                 "(red: the chosen assembly tree)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def bench_plan_cmd(as_json: bool = typer.Option(False, "--json"),
                   sizes: str = typer.Option("2,4,7,14", help="profiles per generated kit chain"),
                   automate: int = typer.Option(0, min=0, help="also plan this many AutoMate plug/socket pairs "
                                                               "(../shared/data/automate)")):
    """Planning time against the number of parts (generated kit chains) and for the shipped examples."""
    from flexasm.experiments.bench_plan import automate_directions, bench_plan

    try:
        counts = [int(v) for v in sizes.split(",")]
    except ValueError:
        raise InputFileError("--sizes", f"{sizes!r}: a comma-separated list of profile counts") from None
    result = bench_plan(counts)
    if automate:
        result["automate"] = automate_directions(automate)
    if as_json:
        print(json.dumps(result))
        return
    t = Table(title="assembly planning: time against parts")
    for col in ("product", "parts", "nodes", "edges", "sequences", "maps s", "graph s", "search s", "total s", "cpu s"):
        t.add_column(col, justify="right")
    for c in result["cases"]:
        ts = c["timings_s"]
        t.add_row(c["product"], str(c["parts"]), str(c["and_or_nodes"]), str(c["and_or_edges"]),
                  f"{c['sequences']:.3g}", f"{ts['disassembly_maps']:.2f}", f"{ts['and_or_graph']:.2f}",
                  f"{ts['grasps_and_search']:.2f}", f"{c['planning_time_s']:.2f}", f"{c['cpu_s']:.2f}")
    Console().print(t)
    if automate:
        a = result["automate"]
        Console().print(f"AutoMate: plug removal direction found for {a['found']} of {a['assemblies']}, "
                        f"planned with a grasp for {a['planned']} ({a['errors']} meshes refused)")


def register(app: typer.Typer, bench_app: typer.Typer) -> None:
    app.command("plan")(plan_cmd)
    bench_app.command("plan")(bench_plan_cmd)
