"""The `autolabel` command line: one typer app, one module per group of subcommands.

Bad input (autolabel.errors.InputError, ConfigError) ends the command with exit code 2 and
a one-line message naming the file and line; the group does it, so every command gets it,
also under typer's CliRunner. Nothing else is caught: real bugs keep their traceback.
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from autolabel.errors import ConfigError, InputError


class BadInputExitsTwo(TyperGroup):
    """A typer group that turns bad-input errors into `error: FILE:LINE: reason` and exit 2."""

    def invoke(self, ctx: typer.Context) -> object:
        try:
            return super().invoke(ctx)
        except (InputError, ConfigError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(2) from error


def build_app() -> typer.Typer:
    """The CLI with every command group registered (imports happen here, not at import time)."""
    from flows.cli import (
        demo_command,
        export_command,
        ingest_command,
        pretrain_command,
        semim_commands,
        serve_command,
        simulate_command,
        tracker_commands,
        train_command,
    )

    app = typer.Typer(
        name="autolabel",
        cls=BadInputExitsTwo,
        help="Semi-supervised 3D LiDAR auto-labelling: simulate, ingest, track, train and serve.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )
    for module in (
        simulate_command,
        ingest_command,
        export_command,
        train_command,
        pretrain_command,
        tracker_commands,
        semim_commands,
        serve_command,
        demo_command,
    ):
        module.register(app)
    return app


app = build_app()


def main() -> None:
    """Console-script entry point."""
    app()
