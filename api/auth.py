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
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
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


def _needed_scope(dependant: Dependant) -> Scope | None:
    """The scope a route's dependency tree checks ('write' wins over 'read'), or None."""
    found: set[Scope] = set()
    pending = [dependant]
    while pending:
        node = pending.pop()
        found.update(scope for scope, check in _CHECKS.items() if node.call is check)
        pending.extend(node.dependencies)
    return "write" if "write" in found else "read" if "read" in found else None


def refusal(request: Request) -> HTTPException | None:
    """The 401/403 that the route's key check would raise for ``request``, or None when it passes.

    Used where FastAPI answers before the dependencies run (a body that fails validation), so
    that a missing key is still 401 and a read key on a write route still 403 (never 422).
    """
    route = request.scope.get("route")
    needed = _needed_scope(route.dependant) if isinstance(route, APIRoute) else None  # others take no key
    if needed is None:
        return None
    presented = presented_key(request)
    if presented is None:
        return _unauthorized("an API key is required: send 'Authorization: Bearer KEY' or 'X-API-Key: KEY'")
    record = request.app.state.autolabel.keys.verify(presented)
    if record is None:
        return _unauthorized("unknown or revoked API key")
    if not record.allows(needed):
        return _forbidden(needed, record)
    return None


def _forbidden(scope: Scope, key: ApiKey) -> HTTPException:
    return HTTPException(
        status_code=403, detail=f"this needs a {scope} key; key {key.key_id!r} has scope {key.scope!r}"
    )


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
            raise _forbidden(scope, key)
        return key

    return check


_CHECKS: dict[Scope, Callable[[ApiKey], Awaitable[ApiKey]]] = {"read": _require("read"), "write": _require("write")}
ReadKey = Annotated[ApiKey, Depends(_CHECKS["read"])]
WriteKey = Annotated[ApiKey, Depends(_CHECKS["write"])]
