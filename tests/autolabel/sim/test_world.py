"""autolabel.sim.world: the static street follows its plan, stands on the ground and keeps off the road.

Most checks use a straight road along +x (arc length s = x, lateral offset = y, left positive),
so a vertex's place relative to the street reads straight off its coordinates.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from autolabel.config import config_from_dict
from autolabel.errors import ConfigError
from autolabel.sim.actors import SIZE_STATISTICS_HWL
from autolabel.sim.config import SimConfig, WorldConfig
from autolabel.sim.layout import Path2D, StreetLayout, Terrain
from autolabel.sim.materials import Material
from autolabel.sim.mesh import Mesh
from autolabel.sim.world import _back_buildings, _buildings, _poles, _vegetation, build_world, random_openings

HALF_WIDTH, SIDEWALK, CURB = 6.5, 3.0, 0.12
FRONT_LINE = HALF_WIDTH + SIDEWALK
S_RANGE = (50.0, 450.0)
FLAT = Terrain((0.0, 0.0), 0.0, np.zeros((0, 2)), np.zeros(0))
STRAIGHT = Path2D.from_segments((0.0, 0.0), 0.0, [(1000.0, 0.0)])
TALLEST_VAN_M = SIZE_STATISTICS_HWL["Van"][0][0] + 2 * SIZE_STATISTICS_HWL["Van"][1][0]  # sizes clip at 2 sd


def _layout(seed: int, road: Path2D = STRAIGHT, terrain: Terrain = FLAT, crossings: tuple[float, ...] = ()
            ) -> StreetLayout:
    rng = np.random.default_rng(1000 + seed)
    openings = {side: random_openings((0.0, 500.0), rng) for side in (-1, 1)}
    return StreetLayout(road, terrain, HALF_WIDTH, SIDEWALK, CURB, 3.3, openings, crossings)


def _vertex_material(mesh: Mesh) -> np.ndarray:
    """(V,) the material of a triangle using each vertex (primitives never share vertices across materials)."""
    material = np.full(len(mesh.vertices), 255, np.int64)
    material[mesh.triangles.ravel()] = np.repeat(mesh.material, 3)
    return material


@given(st.floats(-500.0, 500.0), st.floats(0.0, 2000.0), st.integers(0, 2**32 - 1))
def test_openings_are_7_to_14_m_wide_40_to_140_m_apart_and_start_inside_the_range(
    start: float, length: float, seed: int
) -> None:
    s_range = (start, start + length)
    openings = random_openings(s_range, np.random.default_rng(seed))
    if openings:
        assert s_range[0] + 10.0 <= openings[0][0] < s_range[0] + 60.0
    for a, b in openings:
        assert 7.0 <= b - a < 14.0 and a < s_range[1]
    for (_, b), (a, _) in zip(openings, openings[1:], strict=False):
        assert 40.0 <= a - b < 140.0
    if not openings:  # the first one would have started past the end
        assert length < 60.0


def test_same_seed_same_world_other_seed_other_world() -> None:
    layout = _layout(0)
    first, again, other = (build_world(layout, S_RANGE, WorldConfig(), np.random.default_rng(s)) for s in (3, 3, 4))
    for name in ("vertices", "triangles", "material", "albedo"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert first.n_triangles != other.n_triangles or not np.array_equal(first.vertices, other.vertices)
    assert first.triangles.max() < len(first.vertices) and first.triangles.min() >= 0
    assert len(first.material) == len(first.albedo) == first.n_triangles
    assert set(np.unique(first.material)) >= {Material.ASPHALT, Material.CONCRETE, Material.LANE_PAINT,
                                              Material.FACADE, Material.WINDOW, Material.METAL}


def test_the_ground_is_the_terrain_over_the_route_and_its_margin() -> None:
    terrain = Terrain.random(np.random.default_rng(5), 0.02, 0.05)
    layout = _layout(1, terrain=terrain)
    config = WorldConfig(margin_m=40.0)
    world = build_world(layout, S_RANGE, config, np.random.default_rng(0))
    ground = world.vertices[world.triangles[world.material == Material.ASPHALT].ravel()].astype(np.float64)
    np.testing.assert_allclose(ground[:, 2], terrain.height(ground[:, 0], ground[:, 1]), atol=1e-5)
    assert ground[:, 0].min() <= S_RANGE[0] - 40.0 and ground[:, 0].max() >= S_RANGE[1] - 5.0 + 40.0
    assert ground[:, 1].min() <= -40.0 and ground[:, 1].max() >= 40.0


def test_buildings_stand_sunk_into_sloping_ground_behind_the_sidewalk_clear_of_side_streets() -> None:
    terrain = Terrain((0.014, -0.014), 0.0, np.zeros((0, 2)), np.zeros(0))  # the steepest default grade
    config = WorldConfig()
    checked = 0
    for seed in range(15):
        layout = _layout(seed, terrain=terrain)
        rng = np.random.default_rng(seed)
        for side in (-1, 1):
            for builder in (_buildings, _back_buildings):
                for mesh in builder(layout, side, S_RANGE, layout.openings[side], config, rng):
                    if mesh.material[0] != Material.FACADE:
                        continue
                    checked += 1
                    v = mesh.vertices.astype(np.float64)
                    bottom = v[v[:, 2] < v[:, 2].min() + 1e-3]
                    assert len(bottom) == 4
                    assert np.all(bottom[:, 2] < terrain.height(bottom[:, 0], bottom[:, 1]) - 0.05)  # no gap under
                    height = v[:, 2].max() - terrain.height(v[:, 0], v[:, 1]).max()
                    assert height > config.building_height_m[0] - 1.0
                    assert np.all(side * v[:, 1] >= FRONT_LINE - 1e-4)
                    x0, x1 = v[:, 0].min(), v[:, 0].max()
                    assert not any(a < x1 and b > x0 for a, b in layout.openings[side]), (seed, side, x0, x1)
    assert checked > 500


def test_no_front_building_stands_on_a_corner() -> None:
    # 300 m straight, a 100 m radius bend (curvature 0.01 > 1/150), then straight again.
    road = Path2D.from_segments((0.0, 0.0), 0.0, [(300.0, 0.0), (120.0, 0.01), (400.0, 0.0)])
    for seed in range(10):
        layout = StreetLayout(road, FLAT, HALF_WIDTH, SIDEWALK, CURB, 3.3, {}, ())
        rng = np.random.default_rng(seed)
        for side in (-1, 1):
            for mesh in _buildings(layout, side, (200.0, 520.0), (), WorldConfig(), rng):
                if mesh.material[0] == Material.FACADE:
                    s, _ = road.project(mesh.vertices[:, :2].astype(np.float64))
                    assert not np.any((s > 300.5) & (s < 419.5)), (seed, side, s.min(), s.max())


def test_the_carriageway_is_clear_up_to_the_tallest_van_but_for_its_paint() -> None:
    for seed in range(4):
        layout = _layout(seed, crossings=(200.0,))
        world = build_world(layout, S_RANGE, WorldConfig(), np.random.default_rng(seed))
        v = world.vertices
        over_road = (np.abs(v[:, 1]) < HALF_WIDTH - 0.2) & (v[:, 0] > S_RANGE[0]) & (v[:, 0] < S_RANGE[1])
        raised = v[:, 2] > 0.001
        paint = _vertex_material(world) == Material.LANE_PAINT
        assert np.all(np.abs(v[over_road & paint, 2] - 0.005) < 1e-4)
        assert (over_road & paint).sum() > 400  # the dashes and the zebra crossing
        above = v[over_road & raised & ~paint, 2]
        assert len(above) > 0 and above.min() > TALLEST_VAN_M, above.min()  # lamp arms and tree crowns only


def test_poles_stand_on_the_sidewalk_at_the_curb_edge() -> None:
    layout = _layout(0)
    count = 0
    for side in (-1, 1):
        for mesh in _poles(layout, side, *S_RANGE, WorldConfig(), np.random.default_rng(side + 7)):
            if len(mesh.vertices) != 16:  # signs and lamp arms are boxes; poles are 8-sided cylinders
                continue
            count += 1
            v = mesh.vertices
            assert v[:, 2].min() == pytest.approx(CURB, abs=1e-5) and 3.0 + CURB <= v[:, 2].max() <= 8.0 + CURB
            assert side * v[:, 1].mean() == pytest.approx(HALF_WIDTH + 0.45, abs=1e-4)
    spacing = WorldConfig().pole_spacing_m
    assert 2 * (S_RANGE[1] - S_RANGE[0]) / spacing[1] - 2 <= count <= 2 * (S_RANGE[1] - S_RANGE[0]) / spacing[0]


def test_street_trees_stand_near_the_curb_and_none_grow_when_switched_off() -> None:
    layout = _layout(0)
    trunks = [m for side in (-1, 1)
              for m in _vegetation(layout, side, *S_RANGE, WorldConfig(tree_stretch_probability=1.0),
                                   np.random.default_rng(side + 3))
              if m.material[0] == Material.BARK]
    assert len(trunks) > 2 * (S_RANGE[1] - S_RANGE[0]) / WorldConfig().tree_spacing_m[1]
    for trunk in trunks:
        v = trunk.vertices
        assert v[:, 2].min() == pytest.approx(CURB - 0.25, abs=1e-5)  # rooted a quarter metre into the sidewalk
        assert np.abs(v[:, 1]).mean() == pytest.approx(HALF_WIDTH + 0.3 + 0.12 * SIDEWALK, abs=1e-4)
    bare = WorldConfig(tree_stretch_probability=0.0, hedge_probability=0.0)
    world = build_world(layout, S_RANGE, bare, np.random.default_rng(0))
    assert not np.isin(world.material, [Material.BARK, Material.FOLIAGE]).any()


def test_an_unknown_world_key_is_a_config_error_naming_it() -> None:
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['buildng_height_m'\] for WorldConfig"):
        config_from_dict(SimConfig, {"world": {"buildng_height_m": [4.0, 9.0]}})
    assert config_from_dict(SimConfig, {"world": {"margin_m": 60.0}}).world.margin_m == 60.0
