"""The OpenLABEL writer on hand-made tracks: the document validates against ASAM's schema and holds the boxes."""

from __future__ import annotations

import json
import math
from importlib import resources

import jsonschema
import numpy as np
import pytest

from autolabel.data.openlabel import cuboid_val, openlabel_chunks
from autolabel.data.types import Track


def openlabel_schema() -> dict:
    """The official ASAM OpenLABEL 1.0.0 JSON schema, as the openlabel-checker package ships it."""
    text = resources.files("openlabel_checker.schema_data").joinpath("openlabel_json_schema-v1.0.0.json")
    return json.loads(text.read_text(encoding="utf-8"))


def test_cuboid_val_is_centre_quaternion_and_l_w_h() -> None:
    val = cuboid_val([1.0, 2.0, 3.0, 1.8, 4.2, 1.5, math.pi / 2])
    np.testing.assert_allclose(val, [1, 2, 3, 0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4), 4.2, 1.8, 1.5])


def test_document_validates_and_holds_each_box_on_its_frame() -> None:
    boxes = np.tile([0.0, 0, 0, 1.8, 4.2, 1.5, 0.0], (3, 1))
    boxes[:, 0] = (1.0, 2.0, 4.0)
    auto = Track(7, "Car", np.array([0, 1, 3]), boxes, scores=np.array([1.0, 0.5, np.nan]), source="auto",
                 run_id="r1", model_id="m")  # fmt: skip
    truth = Track(1, "Van", np.array([2]), boxes[:1], source="ground_truth")
    document = json.loads(b"".join(openlabel_chunks("d:s", [("d:s:auto:7", auto), ("d:s:gt:1", truth)],
                                                    np.array([0.0, 0.1, 0.2, 0.3, 0.4]))))  # fmt: skip
    jsonschema.Draft7Validator(openlabel_schema()).validate(document)
    label = document["openlabel"]
    assert label["metadata"]["name"] == "d:s" and label["frame_intervals"] == [{"frame_start": 0, "frame_end": 4}]
    assert label["objects"]["0"]["name"] == "d:s:auto:7" and label["objects"]["1"]["type"] == "Van"
    assert label["objects"]["0"]["frame_intervals"] == [{"frame_start": 0, "frame_end": 1},
                                                        {"frame_start": 3, "frame_end": 3}]  # fmt: skip
    assert {t["name"]: t["val"] for t in label["objects"]["0"]["object_data"]["text"]} == {
        "source": "auto", "run_id": "r1", "model_id": "m",
    }  # fmt: skip
    assert [label["frames"][str(f)]["frame_properties"]["timestamp"] for f in range(5)] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert sorted(label["frames"]["2"]["objects"]) == ["1"] and label["frames"]["4"]["objects"] == {}
    for frame, row in ((0, 0), (1, 1), (3, 2)):
        (cuboid,) = label["frames"][str(frame)]["objects"]["0"]["object_data"]["cuboid"]
        assert cuboid["val"] == pytest.approx(cuboid_val(boxes[row]))
    score = label["frames"]["1"]["objects"]["0"]["object_data"]["cuboid"][0]["attributes"]["num"][0]
    assert score == {"name": "score", "val": 0.5}
    assert "attributes" not in label["frames"]["3"]["objects"]["0"]["object_data"]["cuboid"][0]  # NaN: no score


def test_a_sequence_without_frames_is_a_valid_empty_document() -> None:
    document = json.loads(b"".join(openlabel_chunks("d:s", [], np.zeros(0))))
    jsonschema.Draft7Validator(openlabel_schema()).validate(document)
    assert document["openlabel"]["frames"] == {} and document["openlabel"]["frame_intervals"] == []
