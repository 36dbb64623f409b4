"""``create_app(settings)``: the FastAPI application; nothing is built when this module is imported.

Serve it with ``autolabel serve`` (uvicorn, ``factory=True`` on "api.main:create_app"), which
calls create_app() with the settings read from ``AUTOLABEL_*`` environment variables.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import metadata

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

from api.auth import ReadKey
from api.deps import AppState
from api.errors import error_responses, install_error_handlers
from api.limits import BodySizeLimit, KeyRateLimiter
from api.routes import app_page, datasets, exports, frame_view, health, review, runs, sequences, tracks
from api.runs_backend import RunsBackend
from api.settings import Settings
from api.track_index import TrackIndexCache
from storage.api_keys import KeyRing
from storage.connection import ThreadCursors, store_views
from storage.layout import open_store
from storage.sequence_snapshot import SnapshotCache

DESCRIPTION = """\
Labels of the autolabel store: datasets, sequences, tracks and their boxes, exports, corrections
and runs.

* **Keys**: every route but `/health` needs an API key (`autolabel keys create --scope read|write`),
  sent as `Authorization: Bearer KEY` or `X-API-Key: KEY`. Read keys change nothing.
* **Ids**: a sequence is `DATASET:SEQUENCE` (`kitti:0000`); a track is `DATASET:SEQUENCE:UNIT:TRACK`
  (`kitti:0000:run-3f2a:12`), UNIT being the write unit holding it (`ingest`, `run-<run id>`, `review-...`).
* **Boxes**: LiDAR frame (x forward, y left, z up), `(x, y, z, w, l, h, yaw)` in metres and radians.
* **Paging**: pass a page's `next_cursor` as `?cursor=` to get the next one.
"""


def _version() -> str:
    try:
        return metadata.version("autolabel")
    except metadata.PackageNotFoundError:
        return "0.0.0"


@asynccontextmanager
async def _lifespan(_: FastAPI) -> AsyncIterator[None]:
    # Everything alive at startup (modules, the app) lives as long as the process. Moving it out
    # of the collector's generations keeps full collections short: without this each one walks
    # every object of FastAPI, pydantic and numpy and stalls all requests for tens of ms.
    gc.collect()
    gc.freeze()
    yield


def create_app(settings: Settings | None = None, *, runs_backend: RunsBackend | None = None) -> FastAPI:
    """The application over ``settings`` (default: read from the environment).

    runs_backend: where POST /runs starts flows; default a PrefectRuns on the configured
    Prefect API, or none (POST /runs answers 503) when no Prefect URL is set.
    """
    settings = settings if settings is not None else Settings()
    store = open_store(settings.store_root)
    # Leaves damaged units out, so one bad file does not stop the API; checks every unit in a
    # thread (GET /ready says "checking" until it is done), so start-up reads no unit.
    views = store_views(store, recheck_s=settings.store_recheck_s, check_in_background=True)
    if runs_backend is None and settings.prefect_api_url:
        from api.prefect_runs import PrefectRuns  # imports prefect (seconds), only when it is used

        runs_backend = PrefectRuns(settings.prefect_api_url, settings.prefect_timeout_s)
    state = AppState(
        settings=settings,
        store=store,
        cursors=ThreadCursors(views.conn, views),
        snapshots=SnapshotCache(store, settings.snapshot_cache_size),
        indexes=TrackIndexCache(settings.snapshot_cache_size),
        keys=KeyRing(store),
        run_limiter=KeyRateLimiter("runs started", settings.runs_per_minute, settings.run_burst),
        correction_limiter=KeyRateLimiter("corrections", settings.corrections_per_minute, settings.correction_burst),
        export_limiter=KeyRateLimiter("exports", settings.exports_per_minute, settings.export_burst),
        runs=runs_backend,
        exports=threading.BoundedSemaphore(settings.max_running_exports),
    )
    app = FastAPI(
        title="autolabel",
        version=_version(),
        description=DESCRIPTION,
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
        lifespan=_lifespan,
    )
    app.state.autolabel = state
    install_error_handlers(app)
    for module in (health, datasets, sequences, frame_view, tracks, review, exports, runs, app_page):
        app.include_router(module.router)
    _add_docs(app, settings.public_docs)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(
        CORSMiddleware,
        allow_origins=list(settings.cors_origins),
        allow_methods=["GET", "POST"],
        allow_headers=["Authorization", "X-API-Key", "Content-Type"],
        expose_headers=["Retry-After", "X-Autolabel-Calib", "Content-Disposition"],
    )
    return app


def _add_docs(app: FastAPI, public: bool) -> None:
    """/openapi.json (a read key needed unless ``public``) and, when public, the /docs page."""
    if public:

        @app.get("/openapi.json", include_in_schema=False)
        async def public_openapi() -> JSONResponse:
            return JSONResponse(app.openapi())

        @app.get("/docs", include_in_schema=False)
        async def docs() -> HTMLResponse:
            return get_swagger_ui_html(openapi_url="/openapi.json", title="autolabel API")

        return

    @app.get("/openapi.json", include_in_schema=False, responses=error_responses(401, 403))
    async def openapi(_: ReadKey) -> JSONResponse:
        return JSONResponse(app.openapi())
