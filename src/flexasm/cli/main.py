"""The `flexasm` command line.

User mistakes (`FlexasmError`) end in one line on stderr and exit code 2; logs
go to stderr; `--json` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shlex
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from flexasm.cli import fuzz as _fuzz
from flexasm.cli.output import check_output_dir, check_output_file, experiment_dir, finite, staged_dir
from flexasm.cli.progress import progress as _progress
from flexasm.cli.faults import experiment_faults
from flexasm.errors import ConfigError, FlexasmError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="flexasm: flexible robotic assembly with intrinsic tactile sensing.")
sim_app = typer.Typer(no_args_is_help=True, help="Simulated workcell (MuJoCo).")
log_app = typer.Typer(no_args_is_help=True, help="Robot logs and recordings.")
exp_app = typer.Typer(no_args_is_help=True, help="Reproductions of the publications' experiments (simulated).")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks (JSON out; ratios against baselines in the same run).")
app.add_typer(sim_app, name="sim")
app.add_typer(log_app, name="log")
app.add_typer(exp_app, name="experiment")
app.add_typer(bench_app, name="bench")
from flexasm.cli.plan import register as _register_plan  # noqa: E402  (`flexasm plan`, `flexasm bench plan`)
_register_plan(app, bench_app)
from flexasm.cli.build import register as _register_build  # noqa: E402  (`flexasm validate`, `flexasm build`)
_register_build(app)
from flexasm.cli.serve import register as _register_serve  # noqa: E402  (`flexasm serve`)
_register_serve(app)
exp_app.command("faults")(experiment_faults)

err = Console(stderr=True)


# The demo's unknown fixture offset (mm): 5 mm from where the program believes the fixture is.
DEMO_OFFSET_MM = "5,0,0"
ROBOT_HELP = "iiwa14 | panda | an MJCF/URDF arm file (docs/robots.md)"


def parse_offset(text: str | None, option: str = "--offset") -> list[float]:
    """'x,y,z[,alpha,beta,gamma]' in mm and deg."""
    if not text:
        return [0.0] * 6
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(option, text, "needs comma-separated numbers: x,y,z mm [,alpha,beta,gamma deg]") from None
    if len(vals) not in (3, 6) or not all(map(math.isfinite, vals)):
        raise ConfigError(option, text, "needs 3 (x,y,z mm) or 6 finite values (plus alpha,beta,gamma deg)")
    vals = vals + [0.0] * (6 - len(vals))
    if option == "--offset":  # a hole's offset from its nominal pose: refuse one in the wrong unit
        from flexasm.experiments.scenario_file import check_pose

        try:
            check_pose("true_offset", vals[:3], vals[3:])
        except ConfigError as e:
            raise ConfigError(option, text, e.problem) from None
    return vals


OVERWRITE_HELP = "replace an existing non-empty output folder"


def _run(name: str, offset: list[float], seed: int, record: Optional[Path], show_progress: bool,
         robot: Optional[str] = None):
    from flexasm.experiments.scripted_run import run_scenario
    from flexasm.sim.workcell import ArmConfig

    with _progress(not show_progress, err) as prog:
        task = prog.add_task(f"{name}: scripted insertion", total=None, t=0.0)

        def on_command(i: int, n: int, m) -> None:
            prog.update(task, total=n, completed=i + 1, t=m.t)

        return run_scenario(name, offset, seed=seed, record=record, progress=on_command,
                            arm=ArmConfig.resolve(robot) if robot else None)


@sim_app.command("run")
def sim_run(
    scenario: str = typer.Argument(
        ..., help="profile-fixture | round-peg | round-peg-1mm | square-peg | round-in-square"),
    offset: Optional[str] = typer.Option(
        None, help="true offset of the hole from its nominal pose: x,y,z mm[,a,b,g deg]"),
    seed: int = typer.Option(0, help="seed of the sensor noise"),
    record: Optional[Path] = typer.Option(None, help="write a recording (Parquet + meta.json) into this folder"),
    plot: Optional[Path] = typer.Option(None, help="write a PNG of insertion depth and contact force"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object on stdout"),
    overwrite: bool = typer.Option(False, help="replace an existing recording folder and plot"),
    robot: Optional[str] = typer.Option(None, help=ROBOT_HELP),
):
    """Run the scripted tilt-and-align insertion of a scenario in the MuJoCo workcell."""
    if record is not None:
        check_output_dir(record, overwrite, "--record")
    if plot is not None:
        check_output_file(plot, overwrite, "--plot")
    summary, trace = _run(scenario, parse_offset(offset), seed, record, show_progress=not as_json, robot=robot)
    if plot is not None:
        from flexasm.experiments.figures import plot_insertion

        plot_insertion(trace, summary, plot)
    if as_json:
        print(json.dumps(summary.to_dict()))
    else:
        _print_summary(summary, plot)


def _print_summary(s, plot: Optional[Path] = None) -> None:
    c = Console()
    c.print(f"[bold]{s.scenario}[/bold]  inserted: {'[green]yes' if s.inserted else '[red]no'}[/]  (outcome {s.outcome}"
            + (f": {s.reason}" if s.reason else "") + ")")
    c.print(f"  final pose error      {s.final_position_error_mm:.3f} mm, {s.final_rotation_error_deg:.3f} deg")
    c.print(f"  max contact force     {s.max_contact_force_n:.1f} N")
    c.print(f"  simulated / wall time {s.sim_seconds:.2f} s / {s.wall_seconds:.2f} s  "
            f"(real-time factor {s.real_time_factor:.2f})")
    if s.recording:
        c.print(f"  recording             {s.recording}")
    if plot is not None:
        c.print(f"  plot                  {plot}")


@sim_app.command("view")
def sim_view(
    scenario: str = typer.Argument(..., help="scenario name"),
    out: Path = typer.Option(Path("out/frames"), help="folder for PNG frames when no display is available"),
    frames: int = typer.Option(1, min=1, help="number of frames to render offscreen"),
    width: int = typer.Option(640, min=16), height: int = typer.Option(480, min=16),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Show the workcell: MuJoCo's viewer on a display, otherwise offscreen-rendered PNG frames."""
    from flexasm.sim.view import _has_display, view

    if not _has_display():  # frames go to OUT
        check_output_dir(out, overwrite)

    for line in view(scenario, out, frames, width, height):
        typer.echo(line)


@log_app.command("import")
def log_import(
    source: Path = typer.Argument(..., help="CSV file or ROS 2 bag (folder, .db3 or .mcap)"),
    out: Path = typer.Argument(..., help="recording folder to write"),
    scenario: Optional[str] = typer.Option(None, help="scenario whose parts and nominal pose the log belongs to"),
    topic: str = typer.Option("/joint_states", help="ROS 2 topic of sensor_msgs/JointState"),
    overwrite: bool = typer.Option(False, help="replace an existing recording folder"),
):
    """Convert a robot log (CSV or ROS 2 bag) into a flexasm recording."""
    from flexasm.experiments.logs import import_robot_log

    check_output_dir(out, overwrite, "OUT")

    n = import_robot_log(source, out, scenario=scenario, topic=topic, overwrite=overwrite)
    typer.echo(f"wrote {out} ({n} measurements)")


@app.command()
def estimate(
    recording: Path = typer.Argument(..., help="recording folder (flexasm sim run --record, or flexasm log import)"),
    policy: str = typer.Option("bridge", help="diffusion | gaussian | bridge"),
    n: int = typer.Option(1000, "-N", "--particles", help="number of particles"),
    seed: int = typer.Option(0),
    figure: Optional[Path] = typer.Option(
        None, help="sample-evolution figure (PNG; default: RECORDING/estimate_<policy>_<N>.png)"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help="replace an existing figure"),
):
    """Run the tactile particle filter over a recording (offline); ground truth only for the error."""
    import numpy as np

    from flexasm.estimation.config import EstimatorConfig
    from flexasm.estimation.offline import run_offline
    from flexasm.experiments.figures import sample_evolution
    from flexasm.experiments.narrow_passage import ground_truth_position
    from flexasm.robot.recording import Recording

    cfg = EstimatorConfig(policy=policy, n=n)
    rec = Recording.load(recording)
    fig = figure or Path(recording) / f"estimate_{policy}_{n}.png"
    check_output_file(fig, overwrite, "--figure")
    with _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task(f"estimate ({policy}, N={n}; contact model and compilation first)", total=len(rec))
        res = run_offline(rec, cfg, seed=seed, keep_histograms=True,
                          progress=lambda k, K: prog.update(task, completed=k))
    truth = ground_truth_position(rec) if rec.ground_truth is not None else None
    err_mm = None if truth is None else 1e3 * float(np.linalg.norm(res.final[:3] - truth))
    sample_evolution(res, truth, ("x", "y", "z"), fig, f"{rec.meta.scenario}: {policy}, N={n} (simulated)")
    out = {"recording": str(recording), "policy": policy, "n": n, "steps": len(res.t), "skipped": res.n_skipped,
           "final_estimate_mm": (1e3 * res.final).tolist(), "final_error_mm": err_mm,
           "steps_per_s": res.steps_per_s, "particles_per_s": res.steps_per_s * n, "figure": str(fig),
           "health": res.health}
    if as_json:
        print(json.dumps(out))
    else:
        c = Console()
        c.print(f"final estimate {np.round(1e3 * res.final, 3).tolist()} mm"
                + ("" if err_mm is None else f", error {err_mm:.3f} mm against ground truth"))
        c.print(f"{len(res.t)} steps ({res.n_skipped} skipped), {res.steps_per_s:.1f} steps/s, "
                f"{res.steps_per_s * n:.0f} particles/s; figure {fig}")
        flagged = {k: v for k, v in res.health.items() if k != "accepted" and v}
        if flagged:
            c.print(f"measurement gate: {res.health['accepted']} accepted, flagged {flagged}", highlight=False)


@exp_app.command("narrow-passage")
def experiment_narrow_passage(
    out: Path = typer.Option(Path("out/experiments/narrow-passage"), help="folder for recordings, figures, JSON"),
    quick: bool = typer.Option(False, help="reduced grid (every policy at N=100 and 1000, 10 runs each)"),
    smoke: bool = typer.Option(False, hidden=True, help="a seconds-long version for the test suite"),
    workers: Optional[int] = typer.Option(None, min=1, help="local processes (default: all cores)"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Publication 2 Sec. IV: reliability of diffusion / Gaussian / bridge-test propagation over N."""
    from flexasm.experiments import figures
    from flexasm.experiments.narrow_passage import N_VALUES, POLICIES, run_experiment, write_json

    if smoke:
        grid = dict(n_values=(32,), policies=("bridge",), repetitions=1, n_recordings=1)
    elif quick:
        grid = dict(n_values=(100, 1000), policies=POLICIES, repetitions=2, n_recordings=5)
    else:
        grid = dict(n_values=N_VALUES, policies=POLICIES, repetitions=5, n_recordings=5)
    total = grid["n_recordings"] * len(grid["policies"]) * len(grid["n_values"]) * grid["repetitions"]
    with experiment_dir(out, overwrite), _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task("narrow-passage (filter runs; the recordings first)", total=total)
        result = run_experiment(out, workers=workers, progress=lambda k, K: prog.update(task, total=K, completed=k),
                                log=(lambda s: err.print(s)) if not as_json else None, **grid)
    write_json(result, out / "result.json")
    _experiment_index(out, "Publication 2: narrow passage (simulated)", result, None, [
        figures.error_boxplot(result, out / "fig8_error_boxplot.png"),
        figures.reliability_plot(result, out / "fig9_reliability.png")])
    if as_json:
        print(json.dumps({k: v for k, v in result.items() if k != "runs"}))
    else:
        _print_narrow_passage(result, out)


def _print_compute(result: dict) -> None:
    """The filter's cost per case: median compute per step and, in realtime, the samples it never saw."""
    parts = [f"{n}: {s['median_compute_ms']:.0f} ms per step, {100 * s['passed_over_share']:.0f} % of the samples "
             "passed over" for n, s in result["summary"].items() if "passed_over_share" in s]
    if parts:
        Console().print("estimator: " + "; ".join(parts))


def _print_recordings(rows: list[dict], record_failures: bool) -> None:
    if record_failures:
        kept = [r["recording"] for r in rows if r.get("recording")]
        Console().print(f"recordings of the {len(kept)} failed runs: " + (", ".join(kept) if kept else "none"))


@exp_app.command("locally-guided")
def experiment_locally_guided(
    out: Path = typer.Option(Path("out/experiments/locally-guided"), help="folder for runs.jsonl and result.json"),
    strategy: str = typer.Option("locally-guided", help="locally-guided | combined | tilt-and-align"),
    quick: bool = typer.Option(False, help="4 round and 4 profile runs instead of 25 + 20"),
    smoke_run: bool = typer.Option(False, "--smoke", hidden=True, help="one short run, for the test suite"),
    case: Optional[str] = typer.Option(None, help="only 'round' or 'profile'"),
    friction: Optional[float] = typer.Option(
        None, min=0.0, callback=finite, help="sliding friction between the parts (default: the parts' 0.3)"),
    workers: Optional[int] = typer.Option(None, min=1, help="local processes (default: one per core)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="run on a Ray cluster instead"),
    record_failures: bool = typer.Option(False, "--record-failures",
                                         help="keep the recordings of the failed runs in OUT/recordings"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Publication 5 Sec. V (simulated): locally guided insertion on the hole-offset grids, beside Table II."""
    from rich.table import Table

    from flexasm.experiments.insertion_campaign import (GOALS_LOCALLY_GUIDED, PAPER_LOCALLY_GUIDED,
                                                        locally_guided_cases, run_campaign, smoke, summarise,
                                                        write_json)

    from dataclasses import replace

    if strategy not in ("tilt-and-align", "locally-guided", "combined"):
        raise ConfigError("--strategy", strategy, "must be tilt-and-align, locally-guided or combined")
    if case not in (None, "round", "profile"):
        raise ConfigError("--case", case, "must be 'round' or 'profile'")
    cases = locally_guided_cases(strategy, (case,) if case else ("round", "profile"), quick=quick)
    if friction is not None:
        cases = [replace(c, friction=friction) for c in cases]
    if smoke_run:
        cases = smoke(cases)
    with experiment_dir(out, overwrite), _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task("locally-guided (runs)", total=len(cases))
        rows = run_campaign(cases, out, workers, ray_address,
                            progress=lambda k, n: prog.update(task, completed=k), record_failures=record_failures)
    result = summarise(rows, PAPER_LOCALLY_GUIDED, GOALS_LOCALLY_GUIDED)
    result["strategy"] = strategy
    write_json(result, out / "result.json")
    _experiment_index(out, f"Publication 5 Table II: locally guided ({strategy}, simulated)", result,
                      PAPER_LOCALLY_GUIDED)
    if as_json:
        typer.echo(json.dumps(result, default=float))
        return
    t = Table(title=f"Publication 5 Table II, simulated ({strategy}, realtime)")
    for col in ("case", "runs", "success (paper)", "success", "false succ.", "time s (paper)", "time s",
                "pos. err mm (paper)", "pos. err mm", "goal"):
        t.add_column(col)
    for name, s in result["summary"].items():
        p = PAPER_LOCALLY_GUIDED.get(name, {})
        t.add_row(name, str(s["runs"]), f"{p.get('success_rate', float('nan')):.0%}", f"{s['success_rate']:.0%}",
                  str(s["false_successes"]), f"{p.get('mean_execution_time_s', float('nan')):.1f}",
                  f"{s['mean_execution_time_s']:.1f}",
                  f"{p.get('mean_position_error_mm', float('nan')):.2f}", f"{s['mean_position_error_mm']:.2f}",
                  f">=98 %, <={GOALS_LOCALLY_GUIDED['mean_execution_time_s'].get(name, float('nan')):.0f} s, <=1 mm")
    Console().print(t)
    outcomes = ", ".join(f"{n}: {s['outcomes']}" for n, s in result["summary"].items())
    Console().print(f"outcomes: {outcomes}")
    _print_compute(result)
    Console().print(f"runs and summary: {out / 'result.json'}")
    _print_recordings(rows, record_failures)


@exp_app.command("moving-hole")
def experiment_moving_hole(
    out: Path = typer.Option(Path("out/experiments/moving-hole"), help="folder for runs.jsonl and result.json"),
    runs: int = typer.Option(10, min=1, help="runs per pair and speed (Publication 4: 10)"),
    quick: bool = typer.Option(False, help="one run per pair at 2 mm/s and one per modality case"),
    modalities: bool = typer.Option(True, "--modalities/--no-modalities", help="also the Fig. 16 comparison"),
    smoke_run: bool = typer.Option(False, "--smoke", hidden=True, help="one short run, for the test suite"),
    friction: Optional[float] = typer.Option(
        None, min=0.0, callback=finite, help="sliding friction between the parts (default: the parts' 0.3)"),
    camera_error: Optional[str] = typer.Option(
        None, "--camera-error", help="the camera's calibration error x,y,z mm[,rx,ry,rz deg] in its frame; "
        "0,0,0 an ideal camera (default: PUB4_CAMERA_ERROR, 3.7 mm at the hole)"),
    workers: Optional[int] = typer.Option(None, min=1, help="local processes (default: one per core)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="run on a Ray cluster instead"),
    record_failures: bool = typer.Option(False, "--record-failures",
                                         help="keep the recordings of the failed runs in OUT/recordings"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Publication 4 Sec. 6 (simulated): vision and touch with a carried hole, beside Table 2 and Fig. 16."""
    from rich.table import Table

    from flexasm.experiments.insertion_campaign import (GOALS_MOVING_HOLE, PAPER_MOVING_HOLE, moving_hole_cases,
                                                        run_campaign, smoke, summarise, write_json)

    kw = {}
    if camera_error is not None:
        e = parse_offset(camera_error, "--camera-error")
        kw["camera_error"] = (tuple(e[:3]), tuple(e[3:]))
    cases = moving_hole_cases(runs, modalities=modalities, quick=quick, friction=friction, **kw)
    if smoke_run:
        cases = smoke(cases)
    with experiment_dir(out, overwrite), _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task("moving-hole (runs)", total=len(cases))
        rows = run_campaign(cases, out, workers, ray_address, progress=lambda k, n: prog.update(task, completed=k),
                            record_failures=record_failures)
    result = summarise(rows, PAPER_MOVING_HOLE, GOALS_MOVING_HOLE)
    write_json(result, out / "result.json")
    _experiment_index(out, "Publication 4: moving hole (simulated)", result, PAPER_MOVING_HOLE)
    if as_json:
        typer.echo(json.dumps(result, default=float))
        return
    t = Table(title="Publication 4, simulated (tilt-and-align, realtime; paper: 10/10 per pair at 2 mm/s)")
    for col in ("case", "runs", "success", "false succ.", "final error mm (successful)", "outcomes"):
        t.add_column(col)
    for name, s in result["summary"].items():
        t.add_row(name, str(s["runs"]), f"{s['success_rate']:.0%}", str(s["false_successes"]),
                  f"{s['mean_position_error_mm']:.2f}",
                  ", ".join(f"{k} {v}" for k, v in s["outcomes"].items()))
    Console().print(t)
    Console().print(f"paper: {PAPER_MOVING_HOLE['mean_final_error_mm']} mm mean final error; "
                    f"runs: {out / 'result.json'}")
    _print_compute(result)
    _print_recordings(rows, record_failures)


@exp_app.command("automate")
def experiment_automate(
    subset: int = typer.Option(3, "--subset", min=1, help="the first K AutoMate assemblies (sorted by name)"),
    runs: int = typer.Option(2, "--runs", min=1, help="runs per assembly (hole offsets drawn in +-2 mm, +-2 deg)"),
    out: Path = typer.Option(Path("out/experiments/automate"), help="folder for runs.jsonl and result.json"),
    strategy: str = typer.Option("locally-guided", help="locally-guided | combined | tilt-and-align"),
    seed: int = typer.Option(0, help="seed of the first assembly's first run (recorded per run)"),
    timeout_s: Optional[float] = typer.Option(None, "--timeout-s", min=1.0, callback=finite,
                                              help="simulated seconds before a run gives up (default: the skill's)"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Issue 6 item 5: locally guided insertion of AutoMate plugs into their sockets (+-2 mm, +-2 deg)."""
    from rich.table import Table

    from flexasm.experiments.automate_insert import run_experiment
    from flexasm.experiments.insertion_campaign import write_json

    with experiment_dir(out, overwrite), _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task("automate (runs)", total=subset * runs)
        result = run_experiment(out, subset=subset, runs=runs, strategy=strategy, seed=seed, timeout_s=timeout_s,
                                progress=lambda k, n: prog.update(task, completed=k, total=n))
    write_json(result, out / "result.json")
    _experiment_index(out, "AutoMate assemblies (simulated)", result, {})
    if as_json:
        typer.echo(json.dumps(result, default=float))
        return
    t = Table(title=f"AutoMate plugs into sockets, simulated ({strategy}, realtime, +-2 mm, +-2 deg)")
    for col in ("assembly", "runs", "success", "false succ.", "time s", "pos. err mm", "rot. err deg", "wall s/run",
                "outcomes"):
        t.add_column(col)
    for name, s in result["summary"].items():
        t.add_row(name, str(s["runs"]), f"{s['success_rate']:.0%}", str(s["false_successes"]),
                  f"{s['mean_execution_time_s']:.1f}",
                  f"{s['mean_position_error_mm']:.2f}", f"{s['mean_rotation_error_deg']:.2f}",
                  f"{s['mean_wall_s_per_run']:.0f}", ", ".join(f"{k}: {v}" for k, v in s["outcomes"].items()))
    c = Console()
    c.print(t)
    for r in result["runs"]:
        if not r["success"]:
            c.print(f"{r['case']}: {r['outcome']}: {r['reason']}")
    c.print(f"goal: {result['goals']['success_rate']}; runs and summary: {out / 'result.json'}")


@exp_app.command("sliding-workpiece")
def experiment_sliding_workpiece(
    out: Path = typer.Option(Path("out/experiments/sliding-workpiece"), help="folder for recordings and JSON"),
    quick: bool = typer.Option(
        False, help="N=100, all three propagations, round and square peg, motions t and r, 1 run"),
    smoke: bool = typer.Option(False, hidden=True, help="a short version for the test suite"),
    mu: float = typer.Option(
        0.0, min=0.0, callback=finite, help="Coulomb friction in the likelihood (0: the paper's frictionless model)"),
    sigma_f: Optional[float] = typer.Option(
        None, min=0.0, callback=finite, help="N: fit the contact force around k_C d (default: k_C d)"),
    repetitions: int = typer.Option(10, min=1, help="filter runs per recording and N (Publication 3: 10)"),
    workers: int = typer.Option(os.cpu_count() or 1, min=1, help="local processes for the evaluations"),
    as_json: bool = typer.Option(False, "--json"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
):
    """Publication 3 Sec. IV: tracking a hole pushed over the table (velocity-, constraint-based, diffusion)."""
    from flexasm.experiments.narrow_passage import write_json
    from flexasm.experiments.sliding_workpiece import run_experiment

    if smoke:
        grid = dict(pegs=("round",), motions=("r",), propagations=("velocity", "diffusion"), n_values=(10,),
                    repetitions=1, lifted_motions=("r",))
    elif quick:
        grid = dict(pegs=("round", "square"), motions=("t", "r"), n_values=(100,), repetitions=1)
    else:
        grid = dict(repetitions=repetitions)
    with experiment_dir(out, overwrite), _progress(as_json, err, simulated_time=False) as prog:
        task = prog.add_task("sliding-workpiece (recordings, then filter runs)", total=None)
        result = run_experiment(out, log=(lambda s: err.print(s)) if not as_json else None, mu=mu, sigma_f=sigma_f,
                                workers=workers, progress=lambda k, n: prog.update(task, completed=k, total=n),
                                **grid)
    write_json(result, out / "result.json")
    _experiment_index(out, "Publication 3: sliding workpiece (simulated)", result, None)
    if as_json:
        print(json.dumps({k: v for k, v in result.items() if k != "runs"}))
        return
    from rich.table import Table

    t = Table(title="Publication 3: mean errors during the motion phase (simulated)")
    for col in ("peg", "motion", "peg lifted [mm]", "propagation", "N", "position [mm]", "unprojected [mm]",
                "along the axis [mm]", "rotation [deg]", "lost"):
        t.add_column(col, justify="right")
    for c in result["cases"]:
        t.add_row(c["peg"], c["motion"], f"{c['lift_mm']:g}", c["propagation"], str(c["n"]),
                  f"{c['mean_position_error_mm']:.2f}", f"{c['mean_position_error_unprojected_mm']:.2f}",
                  f"{c['mean_axis_error_mm']:.2f}", f"{c['mean_rotation_error_deg']:.2f}", "yes" if c["lost"] else "")
    c = Console()
    c.print(t)
    c.print("position: the estimate moved out of the penetration that explains the measured force "
            "(unprojected: the particles' mean)")
    c.print(f"peg lifted: {result['fig10_lift_mm']:g} mm off the floor after one second on it, so no force acts "
            "along the axis during the motion (Fig. 10's condition)")
    c.print("paper: position < 0.5 mm (velocity and constraint); round peg, rotation: velocity ~6 deg, "
            "constraint ~1 deg; pure diffusion loses the hole along its axis")
    for f in result.get("figures", []):
        c.print(f"figure: {f}")


def _print_narrow_passage(result: dict, out: Path) -> None:
    from rich.table import Table

    c = Console()
    t = Table(title="Publication 2: reliability S (share of runs with e < 1 mm), simulated")
    t.add_column("policy")
    ns = sorted({int(n) for rel in result["reliability"].values() for n in rel})
    for n in ns:
        t.add_column(f"N={n}", justify="right")
    t.add_column("paper: N for S>95%", justify="right")
    for pol, rel in result["reliability"].items():
        t.add_row(pol, *[f"{100 * rel[str(n)]:.0f} %" if str(n) in rel else "-" for n in ns],
                  str(result["paper"]["min_n_for_95"][pol]))
    c.print(t)
    t2 = Table(title="Median final error e [mm], simulated "
                     "(paper: about 0.5 mm for N > 1000; goal <= 0.5 mm at N >= 1000)")
    t2.add_column("policy")
    for n in ns:
        t2.add_column(f"N={n}", justify="right")
    for pol, med in result["median_error_mm"].items():
        t2.add_row(pol, *[f"{med[str(n)]:.2f}" if str(n) in med else "-" for n in ns])
    c.print(t2)
    t3 = Table(title="Table I: throughput, particles per second (flexasm: median over runs, this machine)")
    t3.add_column("policy")
    t3.add_column("paper", justify="right")
    t3.add_column("flexasm", justify="right")
    t3.add_column("goal", justify="right")
    for pol, pps in result["particles_per_s"].items():
        t3.add_row(pol, str(result["paper"]["particles_per_s"][pol]), f"{pps:,.0f}",
                   f"{result['goals']['bridge_particles_per_s']:,}" if pol == "bridge" else "")
    c.print(t3)
    c.print(f"results: {out / 'result.json'}, "
            f"figures: {out / 'fig8_error_boxplot.png'}, {out / 'fig9_reliability.png'}")


@bench_app.command("estimator")
def bench_estimator_cmd(
    recording: Optional[Path] = typer.Option(
        None, help="recording to filter (default: a fixed profile-fixture recording)"),
    steps: int = typer.Option(30, min=1, help="filter steps per case"),
    as_json: bool = typer.Option(False, "--json"),
):
    """Filter steps and particles per second for each policy at N in {100, 320, 1000, 3162}, beside the same
    filter over MuJoCo's collision detection (N <= 1000, the first steps), in one run."""
    from flexasm.experiments.bench import bench_estimator, bench_recording

    rec = recording or bench_recording(Path("out/bench"))
    result = bench_estimator(rec, steps=steps)
    if as_json:
        print(json.dumps(result))
        return
    from rich.table import Table

    t = Table(title=f"estimator throughput ({result['machine']['numba_threads']} threads)")
    for col in ("policy", "N", "steps/s", "particles/s", "MuJoCo twin steps/s", "ratio"):
        t.add_column(col, justify="right")
    for c in result["cases"]:
        mj = c.get("mujoco_steps_per_s")
        t.add_row(c["policy"], str(c["n"]), f"{c['steps_per_s']:.1f}", f"{c['particles_per_s']:,.0f}",
                  f"{mj:.2f}" if mj else "-", f"{c['ratio_vs_mujoco']:.1f}" if mj else "-")
    Console().print(t)


@bench_app.command("contact")
def bench_contact_cmd(as_json: bool = typer.Option(False, "--json")):
    """Contact queries per second (profile/fixture, round peg/hole; 1 thread and all cores) vs MuJoCo and libigl."""
    from flexasm.experiments.bench_contact import bench_contact

    with _progress(as_json, err, simulated_time=False) as prog:
        prog.add_task("contact benchmark", total=None)
        result = bench_contact()
    if as_json:
        print(json.dumps(result))
        return
    from rich.table import Table

    t = Table(title="contact model: queries per second")
    for col in ("pair", "points", "N", "threads", "VPS", "MuJoCo", "ratio", "libigl", "ratio"):
        t.add_column(col, justify="right")
    for c in result["cases"]:
        t.add_row(c["pair"], str(c["points"]), str(c["n"]), str(c["threads"]), f"{c['queries_per_s']:,.0f}",
                  f"{c['mujoco_queries_per_s']:,.0f}", f"{c['ratio_vs_mujoco']:.1f}",
                  f"{c['sdf_library_queries_per_s']:,.0f}", f"{c['ratio_vs_sdf_library']:.0f}")
    Console().print(t)


def _experiment_index(out: Path, title: str, result: dict, paper: dict | None, figures=()) -> None:
    """The experiment's `index.html`, with the command line that ran it."""
    from flexasm.experiments.replay import REPLAY_FILE, build_replay
    from flexasm.experiments.report import write_experiment_index

    for r in result.get("runs", []):  # a replay for each kept recording (the failed runs)
        rec = r.get("recording") if isinstance(r, dict) else None
        if rec and Path(rec, "meta.json").is_file():
            try:
                build_replay(Path(rec), Path(rec) / REPLAY_FILE)
            except FlexasmError as e:
                err.print(f"no replay for {rec}: {e}")
    write_experiment_index(out, title, result, paper, shlex.join(["flexasm", *sys.argv[1:]]), figures)


def _insert(scenario: str, offset: Optional[str], strategy: Optional[str], timing: str, seed: int, out: Path,
            show: str, overwrite: bool, robot: Optional[str] = None):
    """One adaptive insertion, its report folder written; returns (run, files).

    show: "live" (a table on the terminal), "lines" (a plain line on stderr every few seconds) or "none".
    The folder is written beside `out` and renamed into place when complete (nothing is left by an error).
    """
    import numpy as np
    from rich.live import Live
    from rich.table import Table

    from flexasm.cli.progress import PlainProgress
    from flexasm.experiments.figures import insert_commands, insert_errors, insert_sample_evolution
    from flexasm.experiments.insert_run import run_insertion
    from flexasm.experiments.replay import REPLAY_FILE
    from flexasm.experiments.report import INDEX_FILE, write_run_index
    from flexasm.settings import to_file
    from flexasm.experiments.scenario_file import load_scenario, with_robot
    from flexasm.sim.robot import TimingMode

    if strategy is not None and strategy not in ("tilt-and-align", "locally-guided", "combined"):
        raise ConfigError("--strategy", strategy, "must be tilt-and-align, locally-guided or combined")
    try:
        timing_mode = TimingMode(timing)
    except ValueError:
        raise ConfigError("--timing", timing, "must be 'realtime' or 'lockstep'") from None
    check_output_dir(out, overwrite)
    sc = with_robot(load_scenario(scenario, strategy), robot)
    off = parse_offset(offset) if offset else list(sc.offset_mm_deg)
    state = {}
    lines = PlainProgress()
    line_task = lines.add_task(f"insert {sc.name}") if show == "lines" else None

    def table() -> Table:
        t = Table(title=f"{sc.name}: InsertPart ({sc.config.strategy}, {timing_mode.value})", show_header=False)
        for k, v in state.items():
            t.add_row(k, v)
        return t

    with staged_dir(out, overwrite) as tmp, \
            Live(table(), console=err, transient=True, refresh_per_second=4, auto_refresh=show == "live") as live:
        def progress(d: dict) -> None:
            if show == "none":
                return
            state["t (simulated)"] = f"{d['t']:.1f} s"
            state["phase"] = d["phase"]
            state["estimated goal distance"] = f"{d['goal_distance_mm']:.1f} mm"
            if d.get("spread_mm") is not None:
                state["largest spread (1 sigma)"] = f"{d['spread_mm']:.2f} mm"
            if show == "live":
                live.update(table())
            else:
                lines.update(line_task, status=", ".join(f"{k} {v}" for k, v in state.items()))

        run, skill, truth = run_insertion(sc.scenario, off, sc.config, sc.uncertainty, seed=seed, timing=timing_mode,
                                          record=tmp / "recording", progress=progress)
        run.recording = str(out / "recording")  # where it is once the folder is in place
        inst = sc.scenario.build()
        title = f"{sc.name}, {sc.config.strategy}, offset {np.round(off[:3], 2).tolist()} mm (simulated)"
        files = [
            insert_sample_evolution(skill.trace, truth, inst.H_BCbar, tmp / "sample_evolution.png", title),
            insert_commands(skill.trace, truth, inst.H_BCbar, skill.H_CT, tmp / "commands.png", title),
            insert_errors(skill.trace, truth, inst.H_BCbar, skill.H_CT, tmp / "errors.png", title),
        ]
        files = [out / f.name for f in files]
        summary = {**run.as_dict(), "offset_mm_deg": off, "configuration": {"skill": to_file(sc.config),
                   "estimator": to_file(sc.config.estimator), "uncertainty": {
                       "kind": sc.uncertainty.kind, "position_mm": [1e3 * p for p in sc.uncertainty.position],
                       "rotation_deg": [math.degrees(r) for r in sc.uncertainty.rotation]}},
                   "figures": [str(f) for f in files]}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
        _replay_files(tmp, skill.trace)
        command = shlex.join(["flexasm", "insert", "--scenario", scenario, "--offset",
                              ",".join(f"{v:g}" for v in off), "--strategy", sc.config.strategy,
                              "--timing", timing_mode.value, "--seed", str(seed)])
        write_run_index(tmp, summary, files, command, tmp / REPLAY_FILE)
    return run, files + [out / REPLAY_FILE, out / INDEX_FILE]


def _replay_files(out: Path, trace) -> Path:
    """The skill's estimate beside the recording, and the 3-D replay made from both."""
    from flexasm.experiments.replay import ESTIMATES_FILE, REPLAY_FILE, build_replay, save_estimates

    save_estimates(trace, out / ESTIMATES_FILE)
    return build_replay(out, out / REPLAY_FILE)


def _print_insert(run, out: Path, files) -> None:
    c = Console()
    c.print(f"[bold]{run.scenario}[/bold] ({run.strategy}, {run.timing_mode}, simulated)  success: "
            f"{'[green]yes' if run.success else '[red]no'}[/]  (outcome {run.outcome}: {run.reason})")
    if run.false_success:
        c.print("  [red]false success[/]: the skill believes it succeeded, the true pose is outside the tolerance")
    c.print(f"  execution time        {run.execution_time_s:.1f} s simulated ({run.wall_s:.1f} s wall)")
    c.print(f"  final pose error      {run.final_position_error_mm:.2f} mm, {run.final_rotation_error_deg:.2f} deg")
    c.print(f"  hole estimate error   {run.estimate_error_mm:.2f} mm")
    c.print(f"  estimator             {run.details['median_compute_ms']:.0f} ms median per step, "
            f"{run.details['n_filter_steps']} steps, {run.details['n_commands']} commands")
    c.print(f"  report                {out}  (summary.json, recording/, {', '.join(f.name for f in files)})")


@app.command()
def insert(
    scenario: str = typer.Option(
        "profile-fixture", "--scenario", help="built-in scenario name or a YAML scenario file"),
    offset: Optional[str] = typer.Option(
        None, help="true hole offset x,y,z[,alpha,beta,gamma] in mm/deg (simulation only)"),
    strategy: Optional[str] = typer.Option(
        None, help="tilt-and-align | locally-guided | combined (default: the scenario's)"),
    timing: str = typer.Option(
        "realtime", help="realtime (sim time advances by the estimator's compute time) | lockstep"),
    seed: int = typer.Option(0),
    out: Optional[Path] = typer.Option(None, help="report folder (default out/insert/NAME)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object on stdout"),
    show_progress: bool = typer.Option(True, "--progress/--no-progress"),
    overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
    robot: Optional[str] = typer.Option(None, help=ROBOT_HELP),
):
    """The main job: one adaptive insertion steered by the online tactile estimate, with a report folder."""
    name = Path(scenario).stem if scenario.endswith((".yaml", ".yml")) else scenario
    out = out or Path("out/insert") / name
    show = "none" if not show_progress else "lines" if as_json or not sys.stderr.isatty() else "live"
    run, files = _insert(scenario, offset, strategy, timing, seed, out, show, overwrite, robot)
    if as_json:
        typer.echo(json.dumps(run.summary()))
    else:
        _print_insert(run, out, files)


@app.command()
def demo(out: Path = typer.Option(Path("out/demo"), help="report folder"),
         overwrite: bool = typer.Option(False, help=OVERWRITE_HELP),
         robot: Optional[str] = typer.Option(None, help=ROBOT_HELP)):
    """The main job on embedded defaults: the aluminium profile into its fixture, the fixture 5 mm off
    where the program believes it, found by touch alone (online tactile estimate, adaptive insertion)."""
    show = "live" if sys.stderr.isatty() else "lines"
    run, files = _insert("profile-fixture", DEMO_OFFSET_MM, None, "realtime", 0, out, show, overwrite, robot)
    _print_insert(run, out, files)


@app.command()
def replay(
    path: Path = typer.Argument(..., help="a run's report folder (with recording/) or a recording folder"),
    out: Optional[Path] = typer.Option(None, help="HTML file (default: PATH/replay.html)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing replay file"),
    frames: int = typer.Option(120, min=2, max=2000, help="time-slider steps"),
):
    """A 3-D replay of a run in one HTML file that opens offline: the arm, both parts at their true poses, the
    estimated pose and particle cloud, the commanded set-points and the contact force, on a time slider."""
    from flexasm.experiments.replay import REPLAY_FILE, build_replay, find_run

    files = find_run(path)
    out = out or (files.recording.parent if files.recording != path else path) / REPLAY_FILE
    if out.suffix.lower() != ".html":
        raise ConfigError("--out", str(out), "must be an .html file")
    check_output_file(out, overwrite, "--out")
    build_replay(path, out, max_frames=frames)
    typer.echo(str(out))


@app.command()
def schema() -> None:
    """Print the JSON Schema of scenario files (and presets): every field, its type, unit and default."""
    from flexasm.experiments.scenario_file import InsertScenarioSpec

    typer.echo(json.dumps(InsertScenarioSpec.model_json_schema(), indent=2))


app.command("fuzz")(_fuzz.command)


@app.command()
def version() -> None:
    """Print the version."""
    from flexasm import __version__

    typer.echo(__version__)


def _usage_error(e: BaseException) -> str | None:
    """The one-line message of a command-line usage error (typer's or click's exceptions), else None."""
    import click

    if not isinstance(e, (typer.TyperException, click.exceptions.ClickException)):
        return None
    ctx = getattr(e, "ctx", None)
    where = ctx.command_path if ctx is not None else "flexasm"
    msg = " ".join(e.format_message().split())
    if not msg:  # no arguments: the help was shown
        return ""
    return f"error: {where}: {msg} (see '{where} --help')"


def main() -> None:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    try:
        rc = app(standalone_mode=False)  # a command's typer.Exit(code) comes back as its code
    except FlexasmError as e:
        # One line, unwrapped, whatever the terminal width.
        sys.stderr.write(f"error: {' '.join(str(e).split())}\n")
        sys.exit(2)
    except (typer.Abort, KeyboardInterrupt):
        err.print("aborted")
        sys.exit(130)
    except Exception as e:  # usage errors come through here in non-standalone mode
        import click

        if (line := _usage_error(e)) is not None:
            sys.stderr.write(line + "\n" if line else "")
            sys.exit(2)
        if isinstance(e, (click.exceptions.Exit, typer.Exit)):
            sys.exit(e.exit_code)
        raise
    sys.exit(rc if isinstance(rc, int) and not isinstance(rc, bool) else 0)
