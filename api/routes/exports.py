"""GET /sequences/{sequence_id}/export (download, streamed) and POST /sequences/{sequence_id}/exports
(write the export into the export folder; needs a write key).

format: ``kitti`` (label_02 text), ``openlabel`` (ASAM OpenLABEL 1.0 JSON) or ``mcap`` (Foxglove).
The tracks are those the track filters select; KITTI and MCAP name tracks by number, so their
selection must not mix write units whose numbers repeat (409 says which units to pick from).
Every export, downloaded or written, spends one of the key's export budget (429 past it,
api.limits); an MCAP download holds its export slot until its temp file is streamed and gone.
"""

from __future__ import annotations

import shutil
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse
from starlette.background import BackgroundTask

from api.auth import ReadKey, WriteKey
from api.deps import AppState, IndexDep, SequenceIdPath, StateDep, TrackFilterDep
from api.errors import Conflict, PathRefused, TooManyRequests, error_responses
from api.exports.kitti import check_kitti_tracks, kitti_chunks, sequence_calib
from api.exports.mcap import MEDIA_TYPE as MCAP_MEDIA_TYPE
from api.exports.mcap import mcap_download, write_mcap
from api.paths import resolve_inside
from api.schemas.service import ExportCreate, ExportFormat, ExportWritten
from api.track_index import TrackFilter, TrackIndex
from autolabel.data.openlabel import openlabel_chunks
from autolabel.data.types import Track
from storage.atomic import write_bytes_atomic
from storage.datasets import get_sequence

router = APIRouter(tags=["exports"])
_MEDIA_TYPES = {
    "kitti": "text/plain; charset=utf-8",
    "openlabel": "application/json",
    "mcap": MCAP_MEDIA_TYPE,
}
_SUFFIXES = {"kitti": "txt", "openlabel": "json", "mcap": "mcap"}
_EXPORT_CONTENT = {
    "text/plain": {"schema": {"type": "string"}},
    "application/json": {"schema": {"type": "object"}},
    MCAP_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}},
}


def _selected(index: TrackIndex, wanted: TrackFilter, fmt: ExportFormat) -> list[tuple[str, Track]]:
    chosen = [index.tracks[i] for i in index.select(wanted)]
    if fmt != "openlabel":
        numbers = [stored.track.track_id for stored in chosen]
        if len(set(numbers)) != len(numbers):
            units = sorted({stored.unit for stored in chosen})
            raise Conflict(
                f"the selected tracks come from several write units ({', '.join(units)}) whose track "
                f"numbers repeat; {fmt} names tracks by number: select one with run_id= or source="
            )
    return [(index.api_id(stored), stored.track) for stored in chosen]


def _take_export_slot(state: AppState) -> Callable[[], None]:
    """Take one of the few MCAP export slots (each reads every sweep and, downloaded, holds a temp
    file); 429 when all are taken. -> the slot's release, safe to call more than once."""
    if not state.exports.acquire(blocking=False):
        raise TooManyRequests("as many MCAP exports as allowed are being written or downloaded; try again shortly", 10)
    lock = threading.Lock()
    held = True

    def release() -> None:
        nonlocal held
        with lock:
            if held:
                held = False
                state.exports.release()

    return release


@contextmanager
def _export_slot(state: AppState) -> Iterator[None]:
    """Hold an MCAP export slot while the body runs (see _take_export_slot)."""
    release = _take_export_slot(state)
    try:
        yield
    finally:
        release()


def _mcap_response(
    state: AppState, index: TrackIndex, tracks: list[Track], headers: dict[str, str]
) -> StreamingResponse:
    """The MCAP download; its slot is held until the temp file is streamed and removed, so slow or
    unread downloads cannot pile up temp files (at most ``max_running_exports`` exist)."""
    release = _take_export_slot(state)
    try:
        path, chunks = mcap_download(index.snapshot, tracks, on_close=release)
    except BaseException:
        release()
        raise

    def finish() -> None:  # runs after the response, sent or abandoned (a disconnected client)
        shutil.rmtree(path.parent, ignore_errors=True)
        release()

    return StreamingResponse(chunks, media_type=MCAP_MEDIA_TYPE, headers=headers, background=BackgroundTask(finish))


def _chunks(
    state: AppState, index: TrackIndex, tracks: Sequence[tuple[str, Track]], fmt: ExportFormat
) -> tuple[Iterator[bytes], dict[str, str]]:
    """The export's bytes in pieces, and headers to send with them (not for mcap)."""
    snapshot = index.snapshot
    if fmt == "kitti":
        only_tracks = [track for _, track in tracks]
        check_kitti_tracks(only_tracks)
        info = get_sequence(state.cursor(), state.store, snapshot.dataset, snapshot.sequence)
        calib, how = sequence_calib(info)
        return kitti_chunks(only_tracks, calib, len(snapshot.frames)), {"X-Autolabel-Calib": how}
    return openlabel_chunks(index.sequence_id, tracks, snapshot.frames.timestamp), {}


@router.get(
    "/sequences/{sequence_id}/export",
    response_class=StreamingResponse,
    responses={
        200: {"content": _EXPORT_CONTENT, "description": "The export file."},
        **error_responses(401, 403, 404, 409, 429, 503),
    },
)
def get_export(
    key: ReadKey,
    state: StateDep,
    sequence_id: SequenceIdPath,
    index: IndexDep,
    wanted: TrackFilterDep,
    format: Annotated[ExportFormat, Query(description="kitti, openlabel or mcap.")],
) -> StreamingResponse:
    """Download the sequence's labels: KITTI label_02 text, OpenLABEL 1.0 JSON, or an MCAP for Foxglove."""
    state.export_limiter.take(key.key_id)
    tracks = _selected(index, wanted, format)
    name = f"{index.snapshot.dataset}-{index.snapshot.sequence}.{_SUFFIXES[format]}"
    headers = {"Content-Disposition": f'attachment; filename="{name}"'}
    if format == "mcap":
        return _mcap_response(state, index, [track for _, track in tracks], headers)
    chunks, extra = _chunks(state, index, tracks, format)
    return StreamingResponse(chunks, media_type=_MEDIA_TYPES[format], headers={**headers, **extra})


@router.post(
    "/sequences/{sequence_id}/exports",
    response_model=ExportWritten,
    status_code=201,
    responses=error_responses(400, 401, 403, 404, 409, 413, 429, 503),
)
def post_export(
    key: WriteKey, state: StateDep, sequence_id: SequenceIdPath, index: IndexDep, body: ExportCreate
) -> ExportWritten:
    """Write an export to a file inside the export folder (never outside it, never into the store)."""
    state.export_limiter.take(key.key_id)
    export_dir = state.settings.exports_folder
    target = resolve_inside(body.target, [export_dir], what="target")
    if target == state.store.root or target.is_relative_to(state.store.root):
        raise PathRefused(f"target {body.target!r}: exports may not be written into the store")
    if target.is_dir():
        raise PathRefused(f"target {body.target!r} is a folder; name a file")
    if target.exists() and not body.overwrite:
        raise Conflict(f"target {body.target!r} exists; send overwrite: true to replace it")
    wanted = TrackFilter(body.category, body.source, body.run_id, body.model_id, body.min_confidence)
    tracks = _selected(index, wanted, body.format)
    target.parent.mkdir(parents=True, exist_ok=True)
    if body.format == "mcap":
        with _export_slot(state):
            write_mcap(target, index.snapshot, [track for _, track in tracks])
    else:
        chunks, _ = _chunks(state, index, tracks, body.format)
        write_bytes_atomic(target, b"".join(chunks))
    return ExportWritten(path=str(target), format=body.format, bytes=target.stat().st_size, tracks=len(tracks))
