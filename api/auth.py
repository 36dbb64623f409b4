"""API-key authentication and scopes, as FastAPI dependencies.

A client sends ``Authorization: Bearer KEY`` or ``X-API-Key: KEY`` (keys: storage.api_keys).
No key, or an unknown or revoked one: 401. A read key on a route that changes something
(POST /runs, corrections, writing an export): 403, checked before the body is looked at, so a
read key can change nothing; this is the function-level check COCO Annotator lacked
(CVE-2026-2109). Routes take ``ReadKey`` or ``WriteKey`` and get the caller's ApiKey.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from storage.api_keys import ApiKey, KeyRing, Scope

_bearer = HTTPBearer(auto_error=False, description="Authorization: Bearer <API key>")
_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="The API key itself.")


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(status_code=401, detail=message, headers={"WWW-Authenticate": "Bearer"})


def presented_key(request: Request) -> str | None:
    """The key a request carries (Bearer first, then X-API-Key), or None."""
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    return request.headers.get("x-api-key", "").strip() or None


def is_authenticated(request: Request) -> bool:
    """Whether the request carries a known, unrevoked key (of any scope)."""
    presented = presented_key(request)
    return presented is not None and request.app.state.autolabel.keys.verify(presented) is not None


async def authenticate(
    request: Request,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
    header_key: Annotated[str | None, Security(_header)],
) -> ApiKey:
    """The caller's key record; 401 when no valid key was sent."""
    presented = bearer.credentials if bearer is not None else header_key
    if not presented:
        raise _unauthorized("an API key is required: send 'Authorization: Bearer KEY' or 'X-API-Key: KEY'")
    keys: KeyRing = request.app.state.autolabel.keys
    record = keys.verify(presented.strip())
    if record is None:
        raise _unauthorized("unknown or revoked API key")
    return record


def _require(scope: Scope) -> Callable[[ApiKey], Awaitable[ApiKey]]:
    async def check(key: Annotated[ApiKey, Depends(authenticate)]) -> ApiKey:
        if not key.allows(scope):
            raise HTTPException(
                status_code=403,
                detail=f"this needs a {scope} key; key {key.key_id!r} has scope {key.scope!r}",
            )
        return key

    return check


ReadKey = Annotated[ApiKey, Depends(_require("read"))]
WriteKey = Annotated[ApiKey, Depends(_require("write"))]
