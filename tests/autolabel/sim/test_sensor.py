"""The simulated HDL-64E: beam pattern, range noise, dropout, reflectance, and the ray subset."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autolabel.sim.config import SensorConfig
from autolabel.sim.materials import Material
from autolabel.sim.mesh import box, merge_meshes
from autolabel.sim.sensor import Lidar, MeshScene, beam_pattern

GROUND_Z = -1.73


def ground(size: float = 300.0) -> MeshScene:
    return MeshScene(box((size, size, 1.0), (0.0, 0.0, GROUND_Z - 0.5), 0.0, Material.ASPHALT))


def test_beam_pattern_is_an_hdl64e() -> None:
    pattern = beam_pattern(SensorConfig())
    assert pattern.elevation_deg.shape == (64,)
    assert pattern.elevation_deg.max() == pytest.approx(2.0)
    assert pattern.elevation_deg.min() == pytest.approx(-24.8)
    # The upper block is spaced about 1/3 deg, the lower about 1/2 deg.
    assert np.diff(pattern.elevation_deg[:32]).mean() == pytest.approx(-10.33 / 31, abs=1e-3)
    assert np.diff(pattern.elevation_deg[32:]).mean() == pytest.approx(-15.97 / 31, abs=1e-3)
    assert pattern.n_azimuth == 2118
    assert pattern.directions.shape == (3, 64 * 2118)
    np.testing.assert_allclose(np.linalg.norm(pattern.directions, axis=0), 1.0, atol=1e-6)


def test_flat_ground_returns_lie_on_the_ground_with_two_centimetre_noise() -> None:
    lidar = Lidar(SensorConfig())
    points = lidar.sweep(ground(), MeshScene(merge_meshes([])), np.eye(4), np.random.default_rng(0))
    ranges = np.linalg.norm(points[:, :3], axis=1)
    assert points.dtype == np.float32 and points.shape[1] == 4
    assert ranges.min() >= 2.0 and ranges.max() <= 120.0
    # Only downward beams hit a plane 1.73 m below; points lie on it up to the range noise
    # (seen along a slanted ray, sigma_z = sigma_range * |sin(elevation)| < 2 cm).
    assert np.abs(points[:, 2] - GROUND_Z).max() < 0.12
    near = ranges < 8.0
    residual = points[near, 2] - GROUND_Z
    assert 0.003 < residual.std() < 0.02
    assert np.all((points[:, 3] >= 0) & (points[:, 3] <= 1))
    np.testing.assert_allclose(points[:, 3] * 100, np.round(points[:, 3] * 100), atol=1e-3)  # 0.01 steps


def test_range_noise_and_dropout_on_a_wall() -> None:
    config = replace(SensorConfig(), ego_body=())  # every ray leaves the sensor
    wall = MeshScene(box((0.2, 40.0, 30.0), (10.1, 0.0, 0.0), 0.0, Material.CONCRETE))
    points = Lidar(config).sweep(wall, MeshScene(merge_meshes([])), np.eye(4), np.random.default_rng(1))
    # Range error along each ray: (x - 10) / cos(angle to the wall's normal).
    range_error = (points[:, 0] - 10.0) * np.linalg.norm(points[:, :3], axis=1) / points[:, 0]
    assert range_error.std() == pytest.approx(config.range_noise_m, rel=0.1)
    assert abs(range_error.mean()) < 0.002
    # Rays that reach the wall's face: |azimuth| < atan(20/10) with an elevation inside the wall.
    pattern = beam_pattern(config)
    d = pattern.directions
    t = 10.0 / np.maximum(d[0], 1e-9)
    reaching = (d[0] > 0) & (np.abs(d[1] * t) < 19.5) & (np.abs(d[2] * t) < 14.5)
    assert len(points) / reaching.sum() == pytest.approx(1 - config.dropout, abs=0.01)


def test_glass_loses_more_returns_than_concrete_and_plates_saturate() -> None:
    lidar = Lidar(SensorConfig())
    counts, reflectance = {}, {}
    for material in (Material.CONCRETE, Material.GLASS, Material.RETROREFLECTOR):
        panel = MeshScene(box((0.05, 4.0, 2.0), (8.0, 0.0, 0.0), 0.0, material))
        points = lidar.sweep(panel, MeshScene(merge_meshes([])), np.eye(4), np.random.default_rng(2))
        counts[material], reflectance[material] = len(points), float(np.median(points[:, 3]))
    # Car glass passes 40 % of the pulses into the cabin (head-on, no specular loss).
    assert counts[Material.GLASS] / counts[Material.CONCRETE] == pytest.approx(0.6, abs=0.05)
    assert reflectance[Material.RETROREFLECTOR] > 0.8 > 0.5 > reflectance[Material.CONCRETE]


def test_far_dark_surfaces_lose_returns_and_reflectance_falls_with_range() -> None:
    lidar = Lidar(replace(SensorConfig(), dropout=0.0))
    ratios, medians = [], []
    for distance in (10.0, 40.0, 80.0):
        panel = MeshScene(box((0.05, 0.6 * distance, 0.3 * distance), (distance, 0.0, 0.0), 0.0,
                              Material.FACADE, 0.1))
        points = lidar.sweep(panel, MeshScene(merge_meshes([])), np.eye(4), np.random.default_rng(3))
        ratios.append(len(points))
        medians.append(float(np.median(points[:, 3])) if len(points) else 0.0)
    # The panels subtend the same angles, so without loss they would return the same count.
    assert ratios[0] > ratios[1] > ratios[2]
    assert ratios[2] < 0.5 * ratios[0]
    assert medians[0] > medians[1] >= medians[2]


def test_the_ego_body_hides_the_ground_close_ahead_and_behind() -> None:
    lidar = Lidar(SensorConfig())
    points = lidar.sweep(ground(), MeshScene(merge_meshes([])), np.eye(4), np.random.default_rng(5))
    radius = np.hypot(points[:, 0], points[:, 1])
    azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    ahead, behind, side = np.abs(azimuth) < 10, np.abs(azimuth) > 170, np.abs(np.abs(azimuth) - 90) < 10
    # The lowest laser (-24.8 deg) reaches the ground 3.75 m out; the bonnet and boot block it.
    assert radius[side].min() == pytest.approx(1.73 / np.tan(np.radians(24.8)), abs=0.1)
    assert radius[ahead].min() > 4.3 and radius[behind].min() > 5.0


def test_casting_moving_objects_on_a_ray_subset_changes_nothing() -> None:
    """The per-object azimuth/elevation windows must select every ray that can hit the object."""
    lidar = Lidar(SensorConfig())
    cars = [box((4.0, 1.8, 1.5), (x, y, GROUND_Z + 0.75), 0.3, Material.PAINT) for x, y in
            ((8.0, 3.0), (-15.0, -4.0), (2.0, -2.5), (30.0, 12.0))]
    spheres = np.array([(8.0, 3.0, GROUND_Z + 0.75, 2.5), (-15.0, -4.0, GROUND_Z + 0.75, 2.5),
                        (2.0, -2.5, GROUND_Z + 0.75, 2.5), (30.0, 12.0, GROUND_Z + 0.75, 2.5)])
    tilt = np.eye(4)
    tilt[:3, :3] = np.array([[np.cos(0.02), 0, np.sin(0.02)], [0, 1, 0], [-np.sin(0.02), 0, np.cos(0.02)]])
    tilt[:3, 3] = (1.0, -0.5, 0.1)
    moving = MeshScene(merge_meshes(cars))
    full = lidar.sweep(ground(), moving, tilt, np.random.default_rng(4))
    subset = lidar.sweep(ground(), moving, tilt, np.random.default_rng(4), moving_spheres=spheres)
    np.testing.assert_array_equal(full, subset)
