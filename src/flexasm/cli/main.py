"""The `flexasm` command line."""

from __future__ import annotations

import sys

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="flexasm: flexible robotic assembly with intrinsic tactile sensing.")


@app.command()
def version() -> None:
    """Print the version."""
    from flexasm import __version__

    typer.echo(__version__)


def main() -> None:
    sys.exit(app())
