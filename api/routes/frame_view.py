"""What the review page (/app) reads and writes beyond the track routes: a frame's points as
binary, a box fitted where a person clicked, and a new track a person starts.

GET  /sequences/{id}/frames/{frame}/points   little-endian float32 x y z rows (read key)
POST /sequences/{id}/frames/{frame}/fit-box  the box of the clicked cluster (read key: nothing is stored)
POST /sequences/{id}/tracks                  a new human-reviewed track (write key; storage.new_tracks)
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Path
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response

from api.auth import ReadKey, WriteKey
from api.deps import AppState, SequenceIdPath, SnapshotDep, StateDep
from api.errors import error_responses
from api.schemas.frame_view import POINT_COUNT_HEADER, FitBoxRequest, FittedBox, NewTrackCreate
from api.schemas.tracks import TrackPublic
from autolabel.data.kitti import KITTI_TYPES
from autolabel.refine.cluster_box import NoClusterError, fit_cluster_box
from storage.corrections import Correction
from storage.frames import read_frame
from storage.layout import MissingFromStore
from storage.new_tracks import write_new_track
from storage.sequence_snapshot import SequenceSnapshot

router = APIRouter(tags=["frames"])
FramePath = Annotated[int, Path(ge=0, le=10_000_000, description="Frame index.")]


def _invalid(field: str, message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("body", field), "msg": message, "type": "value_error"}])


def _xyz(state: AppState, snapshot: SequenceSnapshot, frame: int) -> np.ndarray:
    """(N, 3) float32 points of ``frame``; 404 past the sequence's last frame."""
    if frame >= len(snapshot.frames):
        where = f"{snapshot.dataset}:{snapshot.sequence}"
        raise MissingFromStore(f"sequence {where} has frames 0..{len(snapshot.frames) - 1}, not {frame}")
    return read_frame(state.store, snapshot.dataset, snapshot.sequence, frame).points[:, :3]


@router.get(
    "/sequences/{sequence_id}/frames/{frame}/points",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "N rows of x y z, float32 LE."},
        **error_responses(401, 403, 404, 503),
    },
)
async def get_frame_points(
    _: ReadKey, state: StateDep, sequence_id: SequenceIdPath, snapshot: SnapshotDep, frame: FramePath
) -> Response:
    """The frame's points as N * 12 bytes: x, y, z little-endian float32 (LiDAR frame, m).

    The point count is also in the X-Autolabel-Point-Count header.
    """
    xyz = await run_in_threadpool(_xyz, state, snapshot, frame)
    body = np.ascontiguousarray(xyz, dtype="<f4").tobytes()
    return Response(body, media_type="application/octet-stream", headers={POINT_COUNT_HEADER: str(len(xyz))})


@router.post(
    "/sequences/{sequence_id}/frames/{frame}/fit-box",
    response_model=FittedBox,
    responses=error_responses(401, 403, 404, 503),
)
async def post_fit_box(
    _: ReadKey,
    state: StateDep,
    sequence_id: SequenceIdPath,
    snapshot: SnapshotDep,
    frame: FramePath,
    body: FitBoxRequest,
) -> FittedBox:
    """Fit a box to the object at (x, y): ground removed, nearby points clustered, an oriented box fitted.

    422 when nothing stands at the clicked place. Nothing is stored: save it with POST .../tracks.
    """
    xyz = await run_in_threadpool(_xyz, state, snapshot, frame)
    try:
        fitted = await run_in_threadpool(fit_cluster_box, xyz, (body.x, body.y))
    except NoClusterError as error:
        raise HTTPException(status_code=422, detail=f"frame {frame}: {error}") from error
    x, y, z, w, length, h, yaw = (float(v) for v in fitted.box)
    return FittedBox(x=x, y=y, z=z, w=w, l=length, h=h, yaw=yaw, num_points=fitted.num_points, ground_z=fitted.ground_z)


@router.post(
    "/sequences/{sequence_id}/tracks",
    response_model=TrackPublic,
    status_code=201,
    responses=error_responses(400, 401, 403, 404, 413, 503),
)
async def post_new_track(
    key: WriteKey, state: StateDep, sequence_id: SequenceIdPath, snapshot: SnapshotDep, body: NewTrackCreate
) -> Response:
    """Start a human-reviewed track (run id ``first-boxes``) from a person's box(es).

    ``POST /runs`` with flow auto_label and parameters ``{"sequence_id": ..., "init_run_id":
    "first-boxes", "to_end": true}`` then follows it through the sequence.
    """
    if body.category not in KITTI_TYPES:
        raise _invalid("category", f"category must be one of {', '.join(KITTI_TYPES)}")
    ordered = sorted(body.boxes, key=lambda box: box.frame)
    frames = np.array([box.frame for box in ordered], dtype=np.int64)
    boxes = np.array([[b.x, b.y, b.z, b.w, b.l, b.h, b.yaw] for b in ordered], np.float64)
    num_frames = len(snapshot.frames)
    if frames[-1] >= num_frames:
        raise _invalid("boxes", f"frame {int(frames[-1])} is outside the sequence's frames 0..{num_frames - 1}")

    def write() -> Correction:
        return write_new_track(
            state.store,
            state.cursor(),
            snapshot.dataset,
            snapshot.sequence,
            body.category,
            frames,
            boxes,
            reviewer=key.name,
            comment=body.comment,
        )

    correction = await run_in_threadpool(write)
    new_snapshot = await run_in_threadpool(state.snapshots.get, snapshot.dataset, snapshot.sequence)
    index = state.indexes.get(new_snapshot)
    position = index.position[(correction.unit, correction.track.track_id)]
    return Response(index.json_of(position), status_code=201, media_type="application/json")
