"""The `flexasm` command line.

User mistakes (`FlexasmError`) end in one line on stderr and exit code 2; logs
go to stderr; `--json` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from flexasm.errors import ConfigError, FlexasmError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="flexasm: flexible robotic assembly with intrinsic tactile sensing.")
sim_app = typer.Typer(no_args_is_help=True, help="Simulated workcell (MuJoCo).")
log_app = typer.Typer(no_args_is_help=True, help="Robot logs and recordings.")
app.add_typer(sim_app, name="sim")
app.add_typer(log_app, name="log")

err = Console(stderr=True)


def parse_offset(text: str | None) -> list[float]:
    """'x,y,z[,alpha,beta,gamma]' in mm and deg."""
    if not text:
        return [0.0] * 6
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError("--offset", text, "needs comma-separated numbers: x,y,z mm [,alpha,beta,gamma deg]") from None
    if len(vals) not in (3, 6):
        raise ConfigError("--offset", text, "needs 3 (x,y,z mm) or 6 values (plus alpha,beta,gamma deg)")
    return vals + [0.0] * (6 - len(vals))


def _progress(enabled: bool) -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                    TextColumn("t={task.fields[t]:.1f} s"), TimeElapsedColumn(), console=err, disable=not enabled,
                    transient=True)


def _run(name: str, offset: list[float], seed: int, record: Optional[Path], show_progress: bool):
    from flexasm.sim.run import run_scenario

    with _progress(show_progress) as prog:
        task = prog.add_task(f"{name}: scripted insertion", total=None, t=0.0)

        def on_command(i: int, n: int, m) -> None:
            prog.update(task, total=n, completed=i + 1, t=m.t)

        return run_scenario(name, offset, seed=seed, record=record, progress=on_command)


@sim_app.command("run")
def sim_run(
    scenario: str = typer.Argument(..., help="profile-fixture | round-peg | square-peg | round-in-square"),
    offset: Optional[str] = typer.Option(None, help="true offset of the hole from its nominal pose: x,y,z mm[,a,b,g deg]"),
    seed: int = typer.Option(0, help="seed of the sensor noise"),
    record: Optional[Path] = typer.Option(None, help="write a recording (Parquet + meta.json) into this folder"),
    plot: Optional[Path] = typer.Option(None, help="write a PNG of insertion depth and contact force"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object on stdout"),
):
    """Run the scripted tilt-and-align insertion of a scenario in the MuJoCo workcell."""
    summary, trace = _run(scenario, parse_offset(offset), seed, record, show_progress=not as_json)
    if plot is not None:
        from flexasm.sim.plots import plot_insertion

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
    c.print(f"  simulated / wall time {s.sim_seconds:.2f} s / {s.wall_seconds:.2f} s  (real-time factor {s.real_time_factor:.2f})")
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
):
    """Show the workcell: MuJoCo's viewer on a display, otherwise offscreen-rendered PNG frames."""
    from flexasm.sim.view import view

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
    from flexasm.sim.logs import import_robot_log

    n = import_robot_log(source, out, scenario=scenario, topic=topic, overwrite=overwrite)
    typer.echo(f"wrote {out} ({n} measurements)")


@app.command()
def demo(out: Path = typer.Option(Path("out/demo"), help="folder for the recording, plot and summary")):
    """The main job for now: scripted profile-fixture insertion, recorded, summarised and plotted."""
    from flexasm.sim.plots import plot_insertion

    out.mkdir(parents=True, exist_ok=True)
    summary, trace = _run("profile-fixture", [0.0] * 6, 0, out / "recording", show_progress=True)
    plot = out / "insertion.png"
    plot_insertion(trace, summary, plot)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary.to_dict(), indent=2))
    os.replace(tmp, out / "summary.json")
    _print_summary(summary, plot)


@app.command()
def version() -> None:
    """Print the version."""
    from flexasm import __version__

    typer.echo(__version__)


def main() -> None:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    try:
        app(standalone_mode=False)
    except FlexasmError as e:
        # One line, unwrapped, whatever the terminal width.
        sys.stderr.write(f"error: {' '.join(str(e).split())}\n")
        sys.exit(2)
    except (typer.Abort, KeyboardInterrupt):
        err.print("aborted")
        sys.exit(130)
    except Exception as e:  # click usage errors come through here in non-standalone mode
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            sys.exit(2)
        if isinstance(e, click.exceptions.Exit):
            sys.exit(e.exit_code)
        raise
    sys.exit(0)
