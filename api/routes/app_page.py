"""GET /app: the review page (plain HTML, JavaScript and Canvas in api/static), and its files.

The page needs no key to load; every call it makes for data goes to the ordinary API routes
with the key a person typed in (kept in sessionStorage). Nothing is fetched from elsewhere: the
Content-Security-Policy allows this origin only. Plain Canvas 2D, no JavaScript library (the
perspective view too: a pinhole projection with a depth buffer is some 80 lines), so there is
nothing to install, bundle or fetch from a CDN.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from storage.layout import MissingFromStore

router = APIRouter(include_in_schema=False)
STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
PAGE_FILES = {
    "app.js": "text/javascript",
    "views.js": "text/javascript",
    "perspective.js": "text/javascript",
    "app.css": "text/css",
}
HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'",
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


@router.get("/app")
async def review_page() -> FileResponse:
    """The review page."""
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers=HEADERS)


@router.get("/app/{name}")
async def review_page_file(name: str) -> FileResponse:
    """One of the page's own files (only those named in PAGE_FILES)."""
    media_type = PAGE_FILES.get(name)
    if media_type is None:
        raise MissingFromStore(f"the review page has no file {name!r}")
    return FileResponse(STATIC_DIR / name, media_type=media_type, headers=HEADERS)
