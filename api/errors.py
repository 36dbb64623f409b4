"""Errors the routes raise, how they become responses, and how OpenAPI documents them.

Every error body is ``{"detail": "<one sentence naming what was wrong>"}`` (request validation:
FastAPI's ``{"detail": [{"loc", "msg", "type"}, ...]}``, status 422). Nothing a client sends
should end in a 500: store lookups raise MissingFromStore (404), refused paths PathRefused
(400), and a store file that vanished under a query (a sequence being replaced) answers 503.
"""

from __future__ import annotations

import logging
from typing import Any

import duckdb
from fastapi import FastAPI, Request
from fastapi.exception_handlers import request_validation_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from api.auth import is_authenticated
from autolabel.errors import InputError
from storage.layout import MissingFromStore

logger = logging.getLogger(__name__)
UNAUTHENTICATED_PATHS = frozenset({"/health"})
"""The routes that take no key (a validation error there is always 422)."""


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


class ServiceUnavailable(RuntimeError):
    """A dependency (the Prefect API, the store) cannot serve the request now (answered 503)."""


_DESCRIPTIONS = {
    400: "A named path lies outside the data roots, or the body is not JSON at all.",
    401: "No API key, or an unknown or revoked one.",
    403: "The key's scope does not allow this (read keys change nothing).",
    404: "No such dataset, sequence, track, frame or run.",
    409: "The request conflicts with what the store holds.",
    413: "The request body is larger than the configured limit.",
    429: "Too many runs started by this key, too many runs queued, or too many MCAP exports at once.",
    503: "The Prefect API cannot serve this now, or the store changed while it was read (retry).",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries for ``codes``, with the ErrorResponse body."""
    return {code: {"model": ErrorResponse, "description": _DESCRIPTIONS[code]} for code in codes}


def _error(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": message}, status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    """Map the errors above, and the store's, to their status codes."""

    async def missing(_: Request, error: Exception) -> JSONResponse:
        return _error(404, str(error))

    async def refused(_: Request, error: Exception) -> JSONResponse:
        return _error(400, str(error))

    async def invalid(request: Request, error: RequestValidationError) -> JSONResponse:
        # FastAPI decodes a JSON body before any dependency runs, so without this a caller with
        # no key would learn how a body is checked (422) before being told to authenticate.
        if request.url.path not in UNAUTHENTICATED_PATHS and not is_authenticated(request):
            message = "an API key is required: send 'Authorization: Bearer KEY' or 'X-API-Key: KEY'"
            return _error(401, message, {"WWW-Authenticate": "Bearer"})
        return await request_validation_exception_handler(request, error)

    async def conflict(_: Request, error: Exception) -> JSONResponse:
        return _error(409, str(error))

    async def too_many(_: Request, error: Exception) -> JSONResponse:
        retry = error.retry_after_s if isinstance(error, TooManyRequests) else 1
        return _error(429, str(error), {"Retry-After": str(retry)})

    async def unavailable(_: Request, error: Exception) -> JSONResponse:
        return _error(503, str(error), {"Retry-After": "5"})

    async def store_io(_: Request, error: Exception) -> JSONResponse:
        logger.warning("store read failed: %s", error)
        return _error(503, "the store changed while it was read; try again", {"Retry-After": "1"})

    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(MissingFromStore, missing)
    app.add_exception_handler(PathRefused, refused)
    app.add_exception_handler(InputError, refused)
    app.add_exception_handler(Conflict, conflict)
    app.add_exception_handler(TooManyRequests, too_many)
    app.add_exception_handler(ServiceUnavailable, unavailable)
    app.add_exception_handler(duckdb.IOException, store_io)
    app.add_exception_handler(FileNotFoundError, store_io)
