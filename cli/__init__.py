"""The `autolabel` command line: one typer app, one module per group of subcommands.

Bad input (autolabel.errors.InputError, ConfigError) and a store on object storage that cannot
be reached or refuses a request (storage.object_store.ObjectStoreError) end the command with exit
code 2 and a one-line message naming the file and line (or the bucket and key); the group does it,
so every command gets it,
also under typer's CliRunner. Nothing else is caught: real bugs keep their traceback. Prefect
prints nothing of its own unless ``autolabel --verbose`` (cli.prefect_output).
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from autolabel.errors import ConfigError, InputError
from cli.prefect_output import prefect_output
from storage.object_store import ObjectStoreError


class BadInputExitsTwo(TyperGroup):
    """A typer group that turns bad-input errors into `error: FILE:LINE: reason` and exit 2."""

    def invoke(self, ctx: typer.Context) -> object:
        with prefect_output(verbose=bool(ctx.params.get("verbose"))):
            try:
                return super().invoke(ctx)
            except (InputError, ConfigError, ObjectStoreError) as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(2) from error


def _global_options(
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Show Prefect's own logs (its server, every flow and task run)."
    ),
) -> None:
    """Semi-supervised 3D LiDAR auto-labelling: simulate, ingest, track, train and serve."""


def build_app() -> typer.Typer:
    """The CLI with every command group registered (imports happen here, not at import time)."""
    from cli import (
        demo_command,
        export_command,
        ingest_command,
        pretrain_command,
        semim_commands,
        serve_command,
        simulate_command,
        store_command,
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
    app.callback()(_global_options)  # read by BadInputExitsTwo.invoke, before the command runs
    for module in (
        simulate_command,
        ingest_command,
        export_command,
        train_command,
        pretrain_command,
        tracker_commands,
        semim_commands,
        serve_command,
        store_command,
        demo_command,
    ):
        module.register(app)
    return app


def main() -> None:
    """Console-script entry point."""
    build_app()()
