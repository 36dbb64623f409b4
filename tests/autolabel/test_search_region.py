"""build_model_inputs: canonical frame, search-region membership, sampling, priors, batching."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from autolabel import geometry, search_region
from autolabel.config import config_from_dict
from autolabel.errors import ConfigError
from autolabel.model.inputs import TIME_CURRENT, TIME_PREVIOUS
from autolabel.search_region import SearchRegionConfig, build_model_inputs

BOX = torch.tensor([10.0, -5.0, -0.8, 1.8, 4.2, 1.6, 0.7], dtype=torch.float64)
SMALL = SearchRegionConfig(n_prev=64, n_cur=48)


def _cloud(seed: int, n: int, centre: torch.Tensor, spread: float = 6.0) -> torch.Tensor:
    """(n, 4) float32 points scattered around ``centre`` (x, y within +-spread, z within +-2)."""
    rng = np.random.default_rng(seed)
    xyz = centre[:3].numpy() + rng.uniform([-spread, -spread, -2], [spread, spread, 2], size=(n, 3))
    return torch.from_numpy(np.hstack([xyz, rng.uniform(size=(n, 1))]).astype(np.float32))


def _in_region(xyz: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    return geometry.points_in_box(xyz.astype(np.float64), box, margin=margin)


def test_shapes_dtypes_and_time_channel() -> None:
    boxes = torch.stack([BOX, BOX + torch.tensor([3.0, 0, 0, 0, 0, 0, 0], dtype=torch.float64)])
    clouds = [_cloud(0, 500, BOX), _cloud(1, 300, BOX)]
    inputs = build_model_inputs(clouds, [_cloud(2, 400, BOX), _cloud(3, 200, BOX)], boxes, SMALL)
    assert inputs.points.shape == (2, 112, 3) and inputs.points.dtype == torch.float32
    assert inputs.time.shape == inputs.prior.shape == inputs.valid.shape == (2, 112)
    assert inputs.box_aware.shape == (2, 112, 9) and inputs.box_aware.dtype == torch.float32
    assert inputs.valid.dtype == torch.bool and inputs.n_prev == 64
    assert inputs.features().shape == (2, 112, 14)
    torch.testing.assert_close(inputs.box_size, boxes[:, 3:6].float())
    assert torch.all(inputs.time[:, :64] == TIME_PREVIOUS) and torch.all(inputs.time[:, 64:] == TIME_CURRENT)


def test_points_land_in_the_canonical_frame() -> None:
    yaw = float(BOX[6])
    ahead = BOX[:3] + torch.tensor([math.cos(yaw), math.sin(yaw), 0.0], dtype=torch.float64)  # 1 m forward
    left = BOX[:3] + torch.tensor([-math.sin(yaw), math.cos(yaw), 0.5], dtype=torch.float64)
    cloud = torch.stack([BOX[:3], ahead, left]).float()
    inputs = build_model_inputs([cloud], [cloud], BOX[None], SMALL)
    got = {tuple(np.round(p, 5)) for p in inputs.points[0].numpy()}
    assert got == {(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.5)}


def test_sampling_keeps_only_points_in_the_enlarged_box_and_maps_back_to_the_sweep() -> None:
    cloud = _cloud(4, 5000, BOX, spread=8.0)
    inputs = build_model_inputs([cloud], [cloud], BOX[None], SMALL, torch.Generator().manual_seed(3))
    local = inputs.points[0].numpy().astype(np.float64)
    half = np.array([4.2, 1.8, 1.6]) / 2 + SMALL.margin
    assert np.all(np.abs(local) <= half + 1e-5)
    world = geometry.box_to_world(local, BOX.numpy())
    nearest = np.min(np.linalg.norm(world[:, None, :] - cloud[None, :, :3].numpy(), axis=-1), axis=1)
    assert np.all(nearest < 1e-4)
    # Plenty of points in the region: no point is picked twice.
    assert len({tuple(p) for p in inputs.points[0, :64].numpy()}) == 64


def test_few_points_are_all_used_then_repeated() -> None:
    cloud = _cloud(5, 2000, BOX, spread=40.0)
    region = cloud[torch.from_numpy(_in_region(cloud[:, :3].numpy(), BOX.numpy(), SMALL.margin))]
    assert 0 < len(region) < 48  # the test needs a sparse region
    inputs = build_model_inputs([cloud], [cloud], BOX[None], SMALL)
    expected = geometry.world_to_box(region[:, :3].double().numpy(), BOX.numpy())
    for part in (inputs.points[0, :64], inputs.points[0, 64:]):
        distance = np.linalg.norm(part.numpy()[:, None, :] - expected[None, :, :], axis=-1)
        assert np.all(distance.min(axis=1) < 1e-4)  # every slot is a region point
        assert np.all(distance.min(axis=0) < 1e-4)  # every region point fills a slot
    assert inputs.valid.all()


def test_prior_and_box_aware_channels() -> None:
    cloud = _cloud(6, 3000, BOX, spread=4.0)
    inputs = build_model_inputs([cloud], [cloud], BOX[None], SMALL)
    local = inputs.points[0, :64].numpy().astype(np.float64)
    canonical_box = np.array([0, 0, 0, 1.8, 4.2, 1.6, 0.0])
    inside = geometry.points_in_box(local, canonical_box)
    assert inside.any() and not inside.all()
    np.testing.assert_array_equal(inputs.prior[0, :64].numpy(), inside.astype(np.float32))
    assert torch.all(inputs.prior[0, 64:] == 0.5)
    np.testing.assert_allclose(
        inputs.box_aware[0, :64].numpy(), geometry.box_aware_features(local, canonical_box), atol=1e-5
    )
    assert torch.all(inputs.box_aware[0, 64:] == 0)


@pytest.mark.parametrize("sampling", ["random", "first"])
def test_batched_equals_per_sample(sampling: str) -> None:
    config = SearchRegionConfig(n_prev=64, n_cur=48, sampling=sampling)
    boxes = torch.stack([BOX, BOX + torch.tensor([1.0, 2.0, 0, 0.2, 0, 0, -1.0], dtype=torch.float64), BOX])
    prev = [_cloud(7, 4000, BOX), _cloud(8, 100, BOX, spread=30.0), torch.zeros(0, 4)]
    cur = [_cloud(9, 3000, BOX), _cloud(10, 10, BOX, spread=3.0), _cloud(11, 50, BOX)]
    batched = build_model_inputs(prev, cur, boxes, config)
    for i in range(3):
        single = build_model_inputs([prev[i]], [cur[i]], boxes[i : i + 1], config)
        for name in ("points", "time", "prior", "box_aware", "box_size", "valid"):
            torch.testing.assert_close(getattr(batched, name)[i : i + 1], getattr(single, name))


def test_zero_point_samples_are_padding() -> None:
    far = _cloud(12, 100, BOX + torch.tensor([50.0, 0, 0, 0, 0, 0, 0], dtype=torch.float64), spread=1.0)
    inputs = build_model_inputs(
        [torch.zeros(0, 3), far], [far, torch.zeros(0, 3)], torch.stack([BOX, BOX]), SMALL
    )
    assert not inputs.valid.any()
    assert torch.all(inputs.points == 0) and torch.all(inputs.prior == 0) and torch.all(inputs.box_aware == 0)


def test_nan_padding_never_enters_a_region_at_the_origin() -> None:
    origin_box = torch.tensor([0.0, 0, 0, 2, 4, 2, 0], dtype=torch.float64)
    one_point = torch.tensor([[0.5, 0.0, 0.0]])
    inputs = build_model_inputs([one_point, _cloud(13, 500, BOX)], [one_point, one_point],
                                torch.stack([origin_box, origin_box]), SMALL)  # fmt: skip
    assert torch.all(inputs.points[0, :64] == torch.tensor([0.5, 0.0, 0.0]))


def test_shared_sweep_equals_copies() -> None:
    cloud = _cloud(14, 2000, BOX)
    boxes = torch.stack([BOX, BOX + torch.tensor([0.5, 0.5, 0, 0, 0, 0, 0.3], dtype=torch.float64)])
    shared = build_model_inputs([cloud, cloud], [cloud, cloud], boxes, SMALL)
    copies = build_model_inputs([cloud, cloud.clone()], [cloud.clone(), cloud], boxes, SMALL)
    torch.testing.assert_close(shared.points, copies.points)


def test_generator_makes_sampling_deterministic() -> None:
    clouds = [_cloud(15, 3000, BOX)]

    def run(seed: int) -> torch.Tensor:
        return build_model_inputs(
            clouds, clouds, BOX[None], SMALL, torch.Generator().manual_seed(seed)
        ).points

    torch.testing.assert_close(run(1), run(1))
    assert not torch.equal(run(1), run(2))
    # Without a generator the fixed config seed is used: repeatable across calls.
    torch.testing.assert_close(
        build_model_inputs(clouds, clouds, BOX[None], SMALL).points,
        build_model_inputs(clouds, clouds, BOX[None], SMALL).points,
    )


def test_mismatched_batch_is_rejected() -> None:
    with pytest.raises(ValueError, match="clouds for 2 boxes"):
        build_model_inputs([torch.zeros(3, 3)], [torch.zeros(3, 3)], torch.stack([BOX, BOX]), SMALL)


def test_bad_config_values_are_errors() -> None:
    with pytest.raises(ConfigError, match="sampling"):
        config_from_dict(SearchRegionConfig, {"sampling": "fps"})
    with pytest.raises(ConfigError, match="n_prev"):
        SearchRegionConfig(n_prev=0)
    assert config_from_dict(SearchRegionConfig, {"margin": 1, "sampling": "first"}).margin == 1.0


def test_strip_prefilter_selects_the_same_points_as_the_direct_test(monkeypatch: pytest.MonkeyPatch) -> None:
    boxes = torch.stack([BOX, BOX + torch.tensor([0.7, -1.1, 0.1, 0.5, 1.0, 0.0, 2.0], dtype=torch.float64)])
    clouds = [_cloud(16, 6000, BOX, spread=9.0), _cloud(17, 4000, BOX, spread=5.0)]
    results = []
    for limit in (0, 10**9):  # strip path for every cloud, then the direct test for every cloud
        monkeypatch.setattr(search_region, "_DIRECT_TEST_MAX_POINTS", limit)
        results.append(build_model_inputs(clouds, clouds[::-1], boxes, SMALL))
    for name in ("points", "prior", "valid"):
        torch.testing.assert_close(getattr(results[0], name), getattr(results[1], name), rtol=0, atol=0)
