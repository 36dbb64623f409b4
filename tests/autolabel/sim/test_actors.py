"""Procedural object meshes: inside their amodal box at every phase, filling it, animated."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.types import CATEGORIES
from autolabel.sim.actors import ANIMATION_PHASES, BOX_SLACK_M, SIZE_STATISTICS_HWL, make_actor, sample_size
from autolabel.sim.materials import Material


@settings(max_examples=30, deadline=None)
@given(category=st.sampled_from(CATEGORIES), seed=st.integers(0, 2**31), scale=st.floats(0.8, 1.2))
def test_every_mesh_lies_inside_its_box(category: str, seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    w, length, h = (v * scale for v in sample_size(category, rng))
    model = make_actor(category, (w, length, h), rng)
    for mesh in model.meshes:
        v = mesh.vertices
        # Inside the box, with BOX_SLACK_M to spare on every side.
        assert np.all(np.abs(v[:, 0]) <= length / 2 - BOX_SLACK_M + 1e-4)
        assert np.all(np.abs(v[:, 1]) <= w / 2 - BOX_SLACK_M + 1e-4)
        assert v[:, 2].min() >= -1e-4 and v[:, 2].max() <= h + 1e-4
        assert len(mesh.material) == len(mesh.albedo) == mesh.n_triangles
        assert np.all((mesh.albedo >= 0) & (mesh.albedo <= 1))


@pytest.mark.parametrize("category", CATEGORIES)
def test_meshes_fill_their_box(category: str) -> None:
    (h, w, length), _ = SIZE_STATISTICS_HWL[category]
    model = make_actor(category, (w, length, h), np.random.default_rng(0))
    # Over a whole gait cycle (a pedestrian's stride spans the box's length only mid-step).
    extent = np.ptp(np.concatenate([m.vertices for m in model.meshes]), axis=0)
    assert extent[2] == pytest.approx(h, rel=0.05)  # stands on the ground, reaches the top
    fill = {"Car": 0.94, "Van": 0.94, "Pedestrian": 0.7, "Cyclist": 0.88}[category]
    assert extent[0] >= fill * length
    assert extent[1] >= (0.9 if category in ("Car", "Van") else 0.5) * w


def test_vehicles_are_rigid_with_glass_and_plates() -> None:
    car = make_actor("Car", (1.63, 3.88, 1.52), np.random.default_rng(1))
    assert len(car.meshes) == 1 and car.mesh_at(0.0) is car.mesh_at(123.0)
    materials = set(car.meshes[0].material.tolist())
    assert {Material.PAINT, Material.GLASS, Material.TIRE, Material.RETROREFLECTOR} <= materials


@pytest.mark.parametrize("category", ["Pedestrian", "Cyclist"])
def test_walkers_and_riders_are_animated_by_distance(category: str) -> None:
    (h, w, length), _ = SIZE_STATISTICS_HWL[category]
    model = make_actor(category, (w, length, h), np.random.default_rng(2))
    assert len(model.meshes) == ANIMATION_PHASES and model.cycle_m > 0
    first, quarter = model.mesh_at(0.0), model.mesh_at(model.cycle_m / 4)
    assert not np.allclose(first.vertices, quarter.vertices)  # legs moved
    assert model.mesh_at(model.cycle_m) is first  # one cycle later, the same pose


def test_pedestrian_legs_swing_along_the_heading() -> None:
    (h, w, length), _ = SIZE_STATISTICS_HWL["Pedestrian"]
    model = make_actor("Pedestrian", (w, length, h), np.random.default_rng(3))
    reach = [np.ptp(m.vertices[m.vertices[:, 2] < 0.1 * h, 0]) for m in model.meshes]
    assert max(reach) > 0.5  # feet apart mid-stride
    assert min(reach) < 0.3  # feet together when passing


def test_sizes_follow_kitti_statistics() -> None:
    rng = np.random.default_rng(4)
    for category, (mean, std) in SIZE_STATISTICS_HWL.items():
        sizes = np.array([sample_size(category, rng) for _ in range(2000)])  # (w, l, h)
        np.testing.assert_allclose(sizes.mean(0), [mean[1], mean[2], mean[0]], rtol=0.03)
        assert np.all(sizes.std(0) < np.array([std[1], std[2], std[0]]) * 1.05)
