"""``autolabel serve`` (the HTTP API under uvicorn) and ``autolabel keys`` (its API keys).

    autolabel serve --host 127.0.0.1 --port 8000 [--store ROOT]   (default: AUTOLABEL_STORE_ROOT, ./data/store)
    autolabel keys create --scope read|write [--name NAME]    # the key is the last line printed
    autolabel keys list
    autolabel keys revoke KEY_ID

The command line sits above both flows and api (the import-linter layers), so serve imports the
app factory itself (uvicorn's factory mode: the app is built in the serving process). The API
reads its settings from ``AUTOLABEL_*`` environment variables; every command here reads the
store root as cli.store_root says, and serve hands it to the API.
"""

from __future__ import annotations

import os
from enum import StrEnum

import typer

from cli.store_root import STORE_ROOT_VARIABLE, StoreRootOption
from storage.api_keys import create_key, list_keys, revoke_key
from storage.layout import DEFAULT_STORE_ROOT, open_store


class KeyScope(StrEnum):
    read = "read"
    write = "write"


def serve(
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on (0.0.0.0: every interface)."),
    port: int = typer.Option(8000, "--port", min=1, max=65535, help="TCP port."),
    store_root: StoreRootOption = DEFAULT_STORE_ROOT,
    log_level: str = typer.Option("info", "--log-level", help="uvicorn log level."),
) -> None:
    """Serve the HTTP API (FastAPI under uvicorn) until interrupted."""
    import uvicorn  # only this command needs it (and the API's imports)

    from api.main import create_app

    # The app reads its settings from the environment: hand it the root this command resolved.
    os.environ[STORE_ROOT_VARIABLE] = str(store_root)
    # One process: the rate limiter and the snapshot caches live in it.
    uvicorn.run(create_app, factory=True, host=host, port=port, log_level=log_level, workers=1)


def create(
    scope: KeyScope = typer.Option(..., "--scope", help="read: GET routes only; write: also runs, corrections."),
    name: str | None = typer.Option(None, "--name", help="A name to recognise the key by."),
    store_root: StoreRootOption = DEFAULT_STORE_ROOT,
) -> None:
    """Make a new API key and print it, once, as the last line (it cannot be shown again)."""
    try:
        record, key = create_key(open_store(store_root), scope.value, name)
    except ValueError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
    typer.echo(f"created {record.scope} key {record.key_id} ({record.name}); store it now, it is shown once:")
    typer.echo(key)


def list_command(
    store_root: StoreRootOption = DEFAULT_STORE_ROOT,
) -> None:
    """List the keys: id, scope, name, creation time (never the keys themselves)."""
    for record in list_keys(open_store(store_root)):
        typer.echo(f"{record.key_id}  {record.scope:5}  {record.created_at}  {record.name}")


def revoke(
    key_id: str = typer.Argument(..., help="The key's id, as `keys list` shows it."),
    store_root: StoreRootOption = DEFAULT_STORE_ROOT,
) -> None:
    """Revoke a key: requests with it get 401 from then on."""
    if not revoke_key(open_store(store_root), key_id):
        typer.echo(f"error: no key {key_id!r}", err=True)
        raise typer.Exit(code=2)
    typer.echo(f"revoked {key_id}")


def register(app: typer.Typer) -> None:
    """Add ``serve`` and the ``keys`` group to ``app``."""
    app.command("serve")(serve)
    keys = typer.Typer(help="Create, list and revoke API keys (only their hashes are stored).", no_args_is_help=True)
    keys.command("create")(create)
    keys.command("list")(list_command)
    keys.command("revoke")(revoke)
    app.add_typer(keys, name="keys")
