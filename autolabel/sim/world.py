"""The static street scene as one triangle mesh in the world frame.

Ground (a gentle heightfield: asphalt near the road, earth beyond), raised sidewalks with curb
faces, lane paint and zebra crossings, building blocks with glazed windows, poles and signs,
trees, hedges and small clutter. Parked vehicles are added by the scenario (they are labelled
objects). Built once per sequence; everything follows the road's plan (``StreetLayout``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from autolabel.sim.config import WorldConfig
from autolabel.sim.layout import StreetLayout
from autolabel.sim.materials import Material
from autolabel.sim.mesh import Mesh, box, cylinder, ellipsoid, merge_meshes, ribbon

_STRAIGHT_CURVATURE = 1 / 150.0
"""Road stretches curving more than this are corners: no buildings (their offsets would fold)."""


def build_world(layout: StreetLayout, s_range: tuple[float, float], config: WorldConfig,
                rng: np.random.Generator) -> Mesh:
    """The static scene around the road stretch ``s_range`` (arc lengths, metres)."""
    s0, s1 = s_range
    parts = [_ground(layout, s_range, config), _lane_paint(layout, s_range, layout.crossings)]
    for side in (-1, 1):
        openings = layout.openings.get(side, ())
        parts.append(_sidewalk(layout, side, s_range, openings))
        parts += _buildings(layout, side, s_range, openings, config, rng)
        parts += _back_buildings(layout, side, s_range, openings, config, rng)
        parts += _poles(layout, side, s0, s1, config, rng)
        parts += _vegetation(layout, side, s0, s1, config, rng)
    return merge_meshes(parts)


def _ground(layout: StreetLayout, s_range: tuple[float, float], config: WorldConfig) -> Mesh:
    """A heightfield over the route's bounding box plus the margin."""
    xy, _ = layout.road.pose_at(np.arange(s_range[0], s_range[1], 5.0))
    low = xy.min(0) - config.margin_m
    high = xy.max(0) + config.margin_m
    cell = config.ground_cell_m
    gx = np.arange(low[0], high[0] + cell, cell)
    gy = np.arange(low[1], high[1] + cell, cell)
    x, y = np.meshgrid(gx, gy, indexing="ij")
    z = layout.terrain.height(x, y)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange(x.size).reshape(x.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    # One surface material: asphalt (side streets and yards behind the gaps are paved too).
    material = np.full(len(triangles), Material.ASPHALT, np.uint8)
    albedo = np.full(len(triangles), 0.3, np.float32)
    return Mesh(vertices.astype(np.float32), triangles.astype(np.int32), material, albedo)


def random_openings(s_range: tuple[float, float], rng: np.random.Generator) -> tuple[tuple[float, float], ...]:
    """Arc-length intervals of side streets and driveways on one side: 7-14 m wide, 40-140 m apart."""
    openings = []
    s = s_range[0] + rng.uniform(10, 60)
    while s < s_range[1]:
        width = rng.uniform(7.0, 14.0)
        openings.append((s, s + width))
        s += width + rng.uniform(40.0, 140.0)
    return tuple(openings)


def _inside(s: np.ndarray, intervals: Sequence[tuple[float, float]]) -> np.ndarray:
    mask = np.zeros(np.shape(s), bool)
    for a, b in intervals:
        mask |= (s >= a) & (s <= b)
    return mask


def _edge(layout: StreetLayout, s: np.ndarray, lateral: float, dz: float) -> np.ndarray:
    """(N, 3) points at arc lengths s, ``lateral`` off the centreline, ``dz`` above the ground."""
    xy, _ = layout.road.pose_at(s, lateral)
    return np.column_stack([xy, layout.terrain.height(xy[:, 0], xy[:, 1]) + dz])


def _sidewalk(layout: StreetLayout, side: int, s_range: tuple[float, float],
              openings: Sequence[tuple[float, float]]) -> Mesh:
    """Raised sidewalk strips with their curb faces, interrupted at the openings."""
    s = np.arange(s_range[0], s_range[1], 1.0)
    keep = ~_inside(s, openings)
    breaks = np.flatnonzero(np.diff(keep.astype(int)) != 0) + 1
    inner = layout.road_half_width
    outer = inner + layout.sidewalk_width + 6.0  # runs on under the buildings
    h = layout.curb_height
    parts = []
    for chunk, kept in zip(np.split(s, breaks), np.split(keep, breaks), strict=True):
        if len(chunk) < 2 or not kept[0]:
            continue
        curb_bottom = _edge(layout, chunk, side * inner, 0.0)
        curb_top = _edge(layout, chunk, side * inner, h)
        walk_outer = _edge(layout, chunk, side * outer, h)
        parts.append(ribbon(curb_bottom, curb_top, Material.CONCRETE, 0.38))
        parts.append(ribbon(curb_top, walk_outer, Material.CONCRETE, 0.34))
    return merge_meshes(parts)


def _lane_paint(layout: StreetLayout, s_range: tuple[float, float], crossings: Sequence[float]) -> Mesh:
    """Dashed centre line (3 m dashes every 9 m) and zebra crossings, 5 mm above the asphalt."""
    parts = []
    for start in np.arange(s_range[0], s_range[1], 9.0):
        s = np.linspace(start, start + 3.0, 4)
        parts.append(ribbon(_edge(layout, s, -0.06, 0.005), _edge(layout, s, 0.06, 0.005), Material.LANE_PAINT))
    for s_cross in crossings:
        s = np.array([s_cross - 1.5, s_cross + 1.5])
        for lateral in np.arange(-layout.road_half_width + 0.5, layout.road_half_width - 0.5, 1.0):
            parts.append(ribbon(_edge(layout, s, lateral, 0.005), _edge(layout, s, lateral + 0.5, 0.005),
                                Material.LANE_PAINT))
    return merge_meshes(parts)


def _buildings(layout: StreetLayout, side: int, s_range: tuple[float, float],
               openings: Sequence[tuple[float, float]], config: WorldConfig,
               rng: np.random.Generator) -> list[Mesh]:
    """Blocks along straight stretches, fronts ``setback`` behind the sidewalk, with windows."""
    parts = []
    s = s_range[0]
    front_line = layout.road_half_width + layout.sidewalk_width
    while s < s_range[1]:
        frontage = rng.uniform(*config.building_frontage_m)
        span = np.linspace(s, s + frontage, 5)
        curved = np.abs(layout.road.curvature_at(span)).max() > _STRAIGHT_CURVATURE
        blocked = _inside(span, openings).any() or (np.diff(_inside(span, openings)).any())
        if not curved and not blocked:
            parts += _building(layout, side, s + frontage / 2, frontage, front_line, config, rng)
        s += frontage
        if rng.random() < config.building_gap_probability or curved or blocked:
            s += rng.uniform(4.0, 18.0)
    return parts


def _back_buildings(layout: StreetLayout, side: int, s_range: tuple[float, float],
                    openings: Sequence[tuple[float, float]], config: WorldConfig,
                    rng: np.random.Generator) -> list[Mesh]:
    """Blocks 15-60 m behind the front row, clear of side streets and of every part of the road."""
    parts = []
    front_line = layout.road_half_width + layout.sidewalk_width
    count = rng.poisson(config.back_buildings_per_100m * (s_range[1] - s_range[0]) / 100)
    for s_mid in rng.uniform(*s_range, count):
        frontage, depth = rng.uniform(10.0, 40.0), rng.uniform(10.0, 25.0)
        height = rng.uniform(6.0, 25.0)
        low, high = s_mid - frontage / 2 - 3.0, s_mid + frontage / 2 + 3.0
        if any(a < high and b > low for a, b in openings):  # overlap, not samples: openings are narrower
            continue
        lateral = side * (front_line + rng.uniform(15.0, 60.0) + depth / 2)
        xy, heading = layout.road.pose_at(s_mid, lateral)
        corners = xy + np.array([[np.cos(heading), np.sin(heading)]]) * np.array([[-1], [1]]) * frontage / 2
        _, clearance = layout.road.project(np.vstack([xy, corners]), spacing_m=2.0)
        if np.abs(clearance).min() < front_line + 12.0 + depth / 2:
            continue  # it would stand on (another stretch of) the road
        z0 = float(layout.terrain.height(xy[0], xy[1])) - 0.5
        parts.append(box((frontage, depth, height + 0.5), (xy[0], xy[1], z0 + (height + 0.5) / 2), float(heading),
                         Material.FACADE, rng.uniform(0.2, 0.55)))
    return parts


def _building(layout: StreetLayout, side: int, s_mid: float, frontage: float, front_line: float,
              config: WorldConfig, rng: np.random.Generator) -> list[Mesh]:
    setback = rng.uniform(*config.building_setback_m)
    depth = rng.uniform(8.0, 16.0)
    height = rng.uniform(*config.building_height_m)
    lateral = side * (front_line + setback + depth / 2)
    xy, heading = layout.road.pose_at(s_mid, lateral)
    z0 = float(layout.terrain.height(xy[0], xy[1])) - 0.5  # sink into the sloping ground
    albedo = rng.uniform(0.2, 0.55)
    parts = [box((frontage - 0.4, depth, height + 0.5), (xy[0], xy[1], z0 + (height + 0.5) / 2), heading,
                 Material.FACADE, albedo)]
    # Windows: thin glass panes standing 3 cm proud of the facade facing the street.
    face_lateral = side * (front_line + setback - 0.03)
    spacing = rng.uniform(2.4, 3.6)
    for along in np.arange(-frontage / 2 + 1.5, frontage / 2 - 1.0, spacing):
        for floor_z in np.arange(1.0 if rng.random() < 0.5 else 3.5, height - 1.0, 3.0):
            wxy, wheading = layout.road.pose_at(s_mid + along, face_lateral)
            wz = float(layout.terrain.height(wxy[0], wxy[1])) + floor_z + 0.75
            parts.append(box((1.2, 0.04, 1.5), (wxy[0], wxy[1], wz), wheading, Material.WINDOW))
    if rng.random() < config.hedge_probability and setback > 1.0:
        hxy, hheading = layout.road.pose_at(s_mid, side * (front_line + 0.5 * setback))
        hz = float(layout.terrain.height(hxy[0], hxy[1])) + layout.curb_height
        hh = rng.uniform(0.7, 1.8)
        hedge = ellipsoid((frontage / 2 - 0.5, 0.5 * min(setback, 1.6), hh / 2), Material.FOLIAGE,
                          rng.uniform(0.2, 0.4), rings=4, segments=10, jitter=0.15, rng=rng)
        parts.append(hedge.placed(hxy[0], hxy[1], hz + hh / 2, float(hheading)))
    return parts


def _poles(layout: StreetLayout, side: int, s0: float, s1: float, config: WorldConfig,
           rng: np.random.Generator) -> list[Mesh]:
    """Lamp posts and sign poles at the curb edge; some carry a retro-reflective sign."""
    parts = []
    s = s0 + rng.uniform(0, config.pole_spacing_m[1])
    while s < s1:
        xy, heading = layout.road.pose_at(s, side * (layout.road_half_width + 0.45))
        z = float(layout.terrain.height(xy[0], xy[1])) + layout.curb_height
        height = rng.uniform(3.0, 8.0)
        radius = rng.uniform(0.05, 0.13)
        parts.append(cylinder(radius, height, Material.METAL, rng.uniform(0.25, 0.5)).placed(
            xy[0], xy[1], z + height / 2, float(heading)))
        if height < 4.0 or rng.random() < 0.3:
            sign = box((0.03, 0.65, 0.65), (0.0, 0.0, 0.0), 0.0, Material.RETROREFLECTOR)
            parts.append(sign.placed(xy[0], xy[1], z + min(height, 2.6) - 0.4, float(heading)))
        elif height > 6.0:  # a lamp arm reaching over the road
            arm = box((0.12, 1.8, 0.12), (0.0, -side * 0.9, 0.0), 0.0, Material.METAL)
            parts.append(arm.placed(xy[0], xy[1], z + height - 0.1, float(heading)))
        s += rng.uniform(*config.pole_spacing_m)
    return parts


def _vegetation(layout: StreetLayout, side: int, s0: float, s1: float, config: WorldConfig,
                rng: np.random.Generator) -> list[Mesh]:
    """Rows of street trees in some stretches, and sidewalk clutter (bins, bollards, boxes)."""
    parts = []
    s = s0
    while s < s1:
        stretch = rng.uniform(30.0, 120.0)
        if rng.random() < config.tree_stretch_probability:
            # Street trees stand near the curb, clear of the walking lanes (see population.py).
            lateral = side * (layout.road_half_width + 0.3 + 0.12 * layout.sidewalk_width)
            t = s + rng.uniform(0, config.tree_spacing_m[1])
            while t < min(s + stretch, s1):
                parts += _tree(layout, t, lateral, rng)
                t += rng.uniform(*config.tree_spacing_m)
        s += stretch
    for t in np.sort(rng.uniform(s0, s1, int((s1 - s0) / 25))):
        xy, heading = layout.road.pose_at(t, side * (layout.road_half_width + layout.sidewalk_width
                                                     + rng.uniform(0.3, 1.0)))
        z = float(layout.terrain.height(xy[0], xy[1])) + layout.curb_height
        size = (rng.uniform(0.4, 1.2), rng.uniform(0.4, 0.8), rng.uniform(0.6, 1.3))
        parts.append(box(size, (0.0, 0.0, size[2] / 2), 0.0, Material.METAL, rng.uniform(0.1, 0.5)).placed(
            xy[0], xy[1], z, float(heading + rng.uniform(-0.3, 0.3))))
    return parts


def _tree(layout: StreetLayout, s: float, lateral: float, rng: np.random.Generator) -> list[Mesh]:
    xy, _ = layout.road.pose_at(s, lateral)
    z = float(layout.terrain.height(xy[0], xy[1])) + layout.curb_height
    trunk_h = rng.uniform(2.8, 4.2)  # crowns start above the tallest vans
    trunk_r = rng.uniform(0.1, 0.28)
    crown = rng.uniform(1.3, 3.2)
    crown_h = crown * rng.uniform(0.8, 1.4)
    return [
        cylinder(trunk_r, trunk_h + 0.5, Material.BARK, segments=7).placed(xy[0], xy[1], z + trunk_h / 2, 0.0),
        ellipsoid((crown, crown * rng.uniform(0.8, 1.1), crown_h), Material.FOLIAGE, rng.uniform(0.2, 0.4),
                  rings=5, segments=9, jitter=0.2, rng=rng).placed(xy[0], xy[1], z + trunk_h + crown_h,
                                                                   rng.uniform(0, np.pi)),
    ]
