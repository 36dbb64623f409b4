"""Errors the routes raise, how they become responses, and how OpenAPI documents them.

Every error body is ``{"detail": "<one sentence naming what was wrong>"}`` (request validation:
FastAPI's ``{"detail": [{"loc", "msg", "type"}, ...]}``, status 422). Nothing a client sends
should end in a 500: store lookups raise MissingFromStore (404), refused paths PathRefused
(400), and a store file that vanished under a query (a sequence being replaced) answers 503.
A body that fails validation still gets 401/403 first (api.auth.refusal), and NaN or Infinity
in it (Python's json reads them) is named, not echoed as a number. No answer names a server
folder: the store, the data roots and the temp folder read as <store>, <data root N>, <tmp>.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import duckdb
from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field

from api.auth import refusal
from autolabel.errors import InputError
from storage.layout import MissingFromStore, UnitDamaged
from storage.object_store import ObjectStoreError

logger = logging.getLogger(__name__)


class ErrorResponse(BaseModel):
    """The body of every 4xx/5xx answer except 422."""

    detail: str = Field(examples=["no sequence kitti/0042 in the store"])


class PathRefused(ValueError):
    """A file or folder named by a request that lies outside the data roots (answered 400)."""


class Conflict(ValueError):
    """A request that cannot be done with the store as it is (answered 409)."""


class TooManyRequests(RuntimeError):
    """Rate limit or run-queue limit reached (answered 429, with Retry-After)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class UpstreamRefused(ValueError):
    """The Prefect server refused a request as malformed (its 4xx, e.g. bad parameters): answered 422
    as a validation error of ``body.parameters`` whose msg is the server's reason."""


class ServiceUnavailable(RuntimeError):
    """A dependency (the Prefect API, the store) cannot serve the request now (answered 503)."""


_DESCRIPTIONS = {
    400: "A named path lies outside the data roots, or the body is not JSON at all.",
    401: "No API key, or an unknown or revoked one.",
    403: "The key's scope does not allow this (read keys change nothing).",
    404: "No such dataset, sequence, track, frame or run.",
    409: "The request conflicts with what the store holds.",
    413: "The request body is larger than the configured limit.",
    429: "This key's budget of runs, corrections or exports is spent, too many runs are queued, or too many "
    "MCAP exports are being written or downloaded at once (see Retry-After).",
    503: "The Prefect API cannot serve this now, or the store changed while it was read (retry).",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries for ``codes``, with the ErrorResponse body."""
    return {code: {"model": ErrorResponse, "description": _DESCRIPTIONS[code]} for code in codes}


def _error(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": message}, status_code=status, headers=headers)


def _json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by its name ('NaN', 'Infinity', '-Infinity')."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else "Infinity" if value > 0 else "-Infinity"
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(item) for item in value]
    return value


def install_error_handlers(app: FastAPI) -> None:
    """Map the errors above, and the store's, to their status codes."""

    async def missing(_: Request, error: Exception) -> JSONResponse:
        return _error(404, str(error))

    async def refused(_: Request, error: Exception) -> JSONResponse:
        return _error(400, str(error))

    async def invalid(request: Request, error: RequestValidationError) -> JSONResponse:
        # FastAPI decodes a JSON body before any dependency runs, so without this a caller with
        # no key would learn how a body is checked (422) before being told to authenticate, and a
        # read key on a write route would get 422 instead of 403.
        refused_key = refusal(request)
        if refused_key is not None:
            return _error(refused_key.status_code, str(refused_key.detail), refused_key.headers)
        # The errors echo the input; NaN and Infinity (Python's json reads them) are not JSON.
        return JSONResponse({"detail": _json_safe(jsonable_encoder(error.errors()))}, status_code=422)

    async def upstream_refused(_: Request, error: Exception) -> JSONResponse:
        # In the body validation errors' form (FastAPI's documented 422): the parameters are wrong.
        detail = [{"loc": ["body", "parameters"], "msg": str(error), "type": "prefect_refused"}]
        return JSONResponse({"detail": detail}, status_code=422)

    async def conflict(_: Request, error: Exception) -> JSONResponse:
        return _error(409, str(error))

    async def too_many(_: Request, error: Exception) -> JSONResponse:
        retry = error.retry_after_s if isinstance(error, TooManyRequests) else 1
        return _error(429, str(error), {"Retry-After": str(retry)})

    async def unavailable(_: Request, error: Exception) -> JSONResponse:
        return _error(503, str(error), {"Retry-After": "5"})

    async def damaged(_: Request, error: Exception) -> JSONResponse:
        # The message names the unit (dataset:sequence:unit) and its file, never a server path.
        logger.warning("%s", error)
        return _error(503, f"{error}; the rest of the store serves (autolabel store check)", {"Retry-After": "60"})

    async def store_io(request: Request, error: Exception) -> JSONResponse:
        logger.warning("store read failed: %s", error)
        views = request.app.state.autolabel.cursors.views
        if isinstance(error, duckdb.Error) and views is not None:  # a damaged file: later queries leave it out
            await run_in_threadpool(views.query_failed, error)
        return _error(503, "the store changed while it was read; try again", {"Retry-After": "1"})

    async def object_storage(_: Request, error: Exception) -> JSONResponse:
        # The store on S3 cannot be reached or refused a request: the endpoint is the operator's business.
        logger.warning("%s", error)
        return _error(503, "the store's object storage cannot be reached; try again", {"Retry-After": "5"})

    async def store_read(request: Request, error: Exception) -> JSONResponse:
        # DuckDB reports a damaged page as its base Error; its subclasses (binder, catalog, ...) are bugs.
        if type(error) is not duckdb.Error:
            raise error
        return await store_io(request, error)

    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(MissingFromStore, missing)
    app.add_exception_handler(PathRefused, refused)
    app.add_exception_handler(InputError, refused)
    app.add_exception_handler(Conflict, conflict)
    app.add_exception_handler(TooManyRequests, too_many)
    app.add_exception_handler(UpstreamRefused, upstream_refused)
    app.add_exception_handler(ServiceUnavailable, unavailable)
    app.add_exception_handler(duckdb.IOException, store_io)
    app.add_exception_handler(FileNotFoundError, store_io)
    app.add_exception_handler(UnitDamaged, damaged)
    app.add_exception_handler(duckdb.InvalidInputException, store_io)  # a file damaged mid-query
    app.add_exception_handler(duckdb.Error, store_read)  # a damaged page
    app.add_exception_handler(ObjectStoreError, object_storage)
    # Last, so it wraps every handler above (and any added to this list later).
    for error_type, handler in list(app.exception_handlers.items()):
        app.exception_handlers[error_type] = _without_server_paths(handler)


Handler = Callable[[Request, Any], Awaitable[Response]]


def _server_paths(request: Request) -> list[tuple[str, str]]:
    """(absolute folder, the name a client sees for it), longest first (the store lies in a data root)."""
    settings = request.app.state.autolabel.settings
    names = {str(settings.store_root): "<store>", str(settings.exports_folder): "<exports>"}
    for number, root in enumerate(settings.data_roots, start=1):
        names.setdefault(str(root), f"<data root {number}>")
    names.setdefault(str(Path(tempfile.gettempdir()).resolve()), "<tmp>")
    return sorted(names.items(), key=lambda item: len(item[0]), reverse=True)


def _scrub(value: Any, paths: list[tuple[str, str]]) -> Any:
    if isinstance(value, str):
        for folder, name in paths:
            value = value.replace(folder, name)
        return value
    if isinstance(value, dict):
        return {key: _scrub(item, paths) for key, item in value.items()}
    if isinstance(value, list):
        return [_scrub(item, paths) for item in value]
    return value


def _without_server_paths(handler: Handler) -> Handler:
    """``handler`` with the server's folders in its JSON answer replaced by names ('<store>/kitti/...').

    Error texts name files to be useful; where the store and data roots lie on the server is
    the operator's business, not the client's.
    """

    async def scrubbed(request: Request, error: Any) -> Response:
        response = await handler(request, error)
        if not isinstance(response, JSONResponse):
            return response
        body = json.loads(bytes(response.body))
        clean = _scrub(body, _server_paths(request))
        if clean == body:
            return response
        headers = {k: v for k, v in response.headers.items() if k.lower() not in ("content-length", "content-type")}
        return JSONResponse(clean, status_code=response.status_code, headers=headers)

    return scrubbed
