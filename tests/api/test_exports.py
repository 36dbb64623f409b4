"""Exports, each parsed back: KITTI by the project's reader, OpenLABEL by ASAM's JSON schema, MCAP by
the mcap reader; and export targets kept inside the export folder."""

from __future__ import annotations

import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from autolabel.data.kitti import read_labels
from autolabel.data.kitti_calib import default_calib, read_calib
from autolabel.data.mcap_reader import JsonDecoderFactory, read_mcap_frames
from storage.connection import connect
from storage.ingest import ingest_kitti
from storage.tracks import read_tracks
from tests.api.conftest import GROUND_TRUTH, RUN_R1, S1_FRAMES, ApiEnv, make_env
from tests.autolabel.data.test_openlabel import openlabel_schema
from tests.storage.samples import small_kitti_root


def export(env: ApiEnv, query: str) -> object:
    return env.client.get(f"/sequences/synth:s1/export?{query}", headers=env.read)


def test_kitti_export_reads_back_with_the_project_reader(api_env: ApiEnv, tmp_path: Path) -> None:
    response = export(api_env, "format=kitti&run_id=r1")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    assert response.headers["x-autolabel-calib"] == "default"
    assert "content-length" not in response.headers  # streamed
    path = tmp_path / "0000.txt"
    path.write_bytes(response.content)
    tracks = read_labels(path, default_calib())
    assert [t.track_id for t in tracks] == [t.track_id for t in RUN_R1]
    for got, want in zip(tracks, RUN_R1, strict=True):
        np.testing.assert_array_equal(got.frames, want.frames)
        np.testing.assert_allclose(got.boxes[:, :6], want.boxes[:, :6], atol=2e-6)
        yaw_error = np.angle(np.exp(1j * (got.boxes[:, 6] - want.boxes[:, 6])))
        np.testing.assert_allclose(yaw_error, 0, atol=2e-6)
        np.testing.assert_allclose(got.scores, want.scores, atol=1e-6)


def test_kitti_export_of_real_kitti_uses_its_calib(kitti_root: Path, tmp_path: Path) -> None:
    env = make_env(tmp_path / "env")
    source = small_kitti_root(kitti_root, tmp_path / "kitti", n_frames=3, n_points=500)
    ingest_kitti(env.store, source, "kitti", progress=False)
    response = env.client.get("/sequences/kitti:0000/export?format=kitti&source=ground_truth", headers=env.read)
    assert response.status_code == 200
    assert response.headers["x-autolabel-calib"] == "source"
    path = tmp_path / "exported.txt"
    path.write_bytes(response.content)
    calib = read_calib(source / "calib" / "0000.txt")
    got = read_labels(path, calib)
    want = read_labels(source / "label_02" / "0000.txt", calib)
    assert [(t.track_id, t.category) for t in got] == [(t.track_id, t.category) for t in want]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.frames, w.frames)
        np.testing.assert_allclose(g.boxes, w.boxes, atol=1e-4)
        np.testing.assert_array_equal(g.extras["occluded"], w.extras["occluded"])


def test_kitti_export_refuses_repeating_track_numbers(api_env: ApiEnv) -> None:
    response = export(api_env, "format=kitti")  # ground truth, r1 and r2 all have a track 1
    assert response.status_code == 409
    assert "run_id=" in response.json()["detail"] and "run-r1" in response.json()["detail"]


def test_openlabel_export_validates_against_the_asam_schema(api_env: ApiEnv) -> None:
    response = export(api_env, "format=openlabel")
    assert response.status_code == 200
    assert "content-length" not in response.headers
    document = response.json()
    jsonschema.Draft7Validator(openlabel_schema()).validate(document)
    openlabel = document["openlabel"]
    assert openlabel["metadata"]["schema_version"] == "1.0.0"
    tracks = api_env.client.get("/sequences/synth:s1/tracks?limit=100", headers=api_env.read).json()["items"]
    objects = openlabel["objects"]
    assert [objects[str(uid)]["name"] for uid in range(len(objects))] == [t["id"] for t in tracks]
    assert sorted(int(f) for f in openlabel["frames"]) == list(range(S1_FRAMES))
    # Run r1's track 1: every box a cuboid (x, y, z, quaternion, l, w, h) with its score.
    uid = next(u for u, o in objects.items() if o["name"] == "synth:s1:run-r1:1")
    assert objects[uid]["type"] == "Car"
    assert {"name": "run_id", "val": "r1"} in objects[uid]["object_data"]["text"]
    want = RUN_R1[0]
    for row, frame in enumerate(want.frames.tolist()):
        cuboid = openlabel["frames"][str(frame)]["objects"][uid]["object_data"]["cuboid"][0]
        x, y, z, qx, qy, qz, qw, sx, sy, sz = cuboid["val"]
        wx, wy, wz, ww, wl, wh, wyaw = want.boxes[row]
        np.testing.assert_allclose([x, y, z, sx, sy, sz], [wx, wy, wz, wl, ww, wh])
        assert (qx, qy) == (0.0, 0.0)
        assert math.atan2(qz, qw) * 2 == pytest.approx(math.atan2(math.sin(wyaw), math.cos(wyaw)))
        assert cuboid["attributes"]["num"] == [{"name": "score", "val": pytest.approx(want.scores[row])}]
    ground_truth = next(u for u, o in objects.items() if o["name"] == "synth:s1:ingest:1")
    assert "attributes" not in openlabel["frames"]["0"]["objects"][ground_truth]["object_data"]["cuboid"][0]


def test_mcap_export_opens_with_the_mcap_reader(api_env: ApiEnv, tmp_path: Path) -> None:
    response = export(api_env, "format=mcap&run_id=r1")
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/x-mcap"
    path = tmp_path / "r1.mcap"
    path.write_bytes(response.content)
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[JsonDecoderFactory()])
        schemas = {
            c.topic: reader.get_summary().schemas[c.schema_id].name for c in reader.get_summary().channels.values()
        }
        assert schemas == {"/lidar/points": "foxglove.PointCloud", "/labels/boxes": "foxglove.SceneUpdate"}
        scenes = [d for _, _, _, d in reader.iter_decoded_messages(topics=["/labels/boxes"])]
    assert len(scenes) == S1_FRAMES
    for frame, scene in enumerate(scenes):
        ids = [e["id"] for e in scene["entities"]]
        assert ids == [f"track-{t.track_id}" for t in RUN_R1 if frame in t.frames]
    first = RUN_R1[0]
    centres = [
        next(e for e in scenes[f]["entities"] if e["id"] == "track-1")["cubes"][0]["pose"]["position"]["x"]
        for f in first.frames
    ]
    np.testing.assert_allclose(centres, first.boxes[:, 0])
    frames = read_mcap_frames(path).frames
    assert [len(f.points) for f in frames] == [50] * S1_FRAMES


def test_bad_export_format_is_422(api_env: ApiEnv) -> None:
    response = export(api_env, "format=las")
    assert response.status_code == 422
    assert "kitti" in response.json()["detail"][0]["msg"]
    assert export(api_env, "run_id=r1").status_code == 422  # format is required


def test_export_written_to_a_target(writable_env: ApiEnv) -> None:
    body = {"format": "kitti", "target": "reviews/r1.txt", "run_id": "r1"}
    response = writable_env.client.post("/sequences/synth:s1/exports", json=body, headers=writable_env.write)
    assert response.status_code == 201, response.text
    written = Path(response.json()["path"])
    assert written == writable_env.data_root / "exports" / "reviews" / "r1.txt"
    assert response.json()["tracks"] == len(RUN_R1) and response.json()["bytes"] == written.stat().st_size
    assert [t.track_id for t in read_labels(written, default_calib())] == [t.track_id for t in RUN_R1]
    again = writable_env.client.post("/sequences/synth:s1/exports", json=body, headers=writable_env.write)
    assert again.status_code == 409
    body["overwrite"] = True
    assert (
        writable_env.client.post("/sequences/synth:s1/exports", json=body, headers=writable_env.write).status_code
        == 201
    )


@pytest.mark.parametrize(
    "target",
    [
        "../outside.txt",
        "a/../../outside.txt",
        "/etc/passwd",
        "file:///etc/passwd",
        "s3://bucket/x.txt",
        "~/x.txt",
        "C:\\x.txt",
    ],
)
def test_export_targets_outside_the_export_folder_are_400(writable_env: ApiEnv, target: str) -> None:
    """MLflow CVE-2023-6977: a path in a request must never reach outside the configured roots."""
    body = {"format": "openlabel", "target": target}
    response = writable_env.client.post("/sequences/synth:s1/exports", json=body, headers=writable_env.write)
    assert response.status_code == 400, response.text
    assert repr(target) in response.json()["detail"]
    assert not (writable_env.data_root.parent / "outside.txt").exists()


def test_export_target_through_a_symlink_out_is_400(
    writable_env: ApiEnv, tmp_path_factory: pytest.TempPathFactory
) -> None:
    outside = tmp_path_factory.mktemp("outside")
    exports = writable_env.data_root / "exports"
    exports.mkdir()
    (exports / "link").symlink_to(outside, target_is_directory=True)
    body = {"format": "openlabel", "target": "link/x.json"}
    response = writable_env.client.post("/sequences/synth:s1/exports", json=body, headers=writable_env.write)
    assert response.status_code == 400
    assert "symlink" in response.json()["detail"]
    assert list(outside.iterdir()) == []


def test_exports_never_go_into_the_store(tmp_path: Path) -> None:
    env = make_env(tmp_path, export_dir=tmp_path)  # the store lies inside the export folder here
    body = {"format": "openlabel", "target": "store/sequences/x.json"}
    response = env.client.post("/sequences/synth:s1/exports", json=body, headers=env.write)
    assert response.status_code == 400
    assert "store" in response.json()["detail"]
    assert len(read_tracks(connect(env.store), "synth", "s1")) == len(GROUND_TRUTH) + 7


def test_mcap_exports_past_the_configured_number_at_once_are_429(writable_env: ApiEnv) -> None:
    """Each MCAP export reads every sweep: a read key must not be able to start them without bound."""
    slots = writable_env.client.app.state.autolabel.exports
    for _ in range(writable_env.settings.max_running_exports):
        assert slots.acquire(blocking=False)  # exports already being written
    try:
        response = export(writable_env, "format=mcap&run_id=r1")
        assert response.status_code == 429
        assert response.headers["retry-after"] == "10"
        assert export(writable_env, "format=openlabel&run_id=r1").status_code == 200  # text exports still go
    finally:
        for _ in range(writable_env.settings.max_running_exports):
            slots.release()
    assert export(writable_env, "format=mcap&run_id=r1").status_code == 200
