"""Procedural meshes of the four object categories, sized like KITTI's and fitted to their boxes.

Object frame: x along the heading, y to the left, z up, the box's bottom centre at the origin.
Every mesh lies inside its amodal box [-l/2, l/2] x [-w/2, w/2] x [0, h] at every animation phase,
BOX_SLACK_M clear of its sides, so the box of constant size is the ground truth in every frame.

- Car: a body with a sloping bonnet, a glass cabin with a painted roof, four wheels, number plates
  and rear lights.
- Van: a tall body, a short sloping nose, a steep windscreen and side windows.
- Pedestrian: torso, head, swinging legs and arms (phase from the distance walked).
- Cyclist: a bicycle (spoked wheels, frame, handlebar) and a leaning rider pedalling, some with
  a backpack.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from autolabel.sim.materials import Material
from autolabel.sim.mesh import Mesh, box, cylinder, ellipsoid, frustum, hexahedron, merge_meshes, prism_xz

# Box sizes (height, width, length) in metres: mean and standard deviation over all labelled boxes
# of KITTI tracking training sequences 0001-0020, from
# `python benchmarks/calibrate_sim_statistics.py ../shared/data/kitti-tracking-mini/training`.
SIZE_STATISTICS_HWL: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "Car": ((1.52, 1.63, 3.88), (0.13, 0.11, 0.42)),
    "Van": ((2.17, 1.87, 4.98), (0.33, 0.17, 0.80)),
    "Pedestrian": ((1.76, 0.73, 0.89), (0.10, 0.14, 0.20)),
    "Cyclist": ((1.74, 0.67, 1.75), (0.10, 0.15, 0.13)),
}
ANIMATION_PHASES = 12
"""Animated actors keep this many pre-built poses per gait or pedalling cycle."""
BOX_SLACK_M = 0.05
"""Gap between the surface and its box on each side (annotators draw boxes around the points,
so range noise on a face must not carry half its points out of the box)."""


class ActorModel:
    """An object's shape: one rigid mesh, or ANIMATION_PHASES poses over one motion cycle, each
    built the first time it is needed (most objects are seen in a few poses only).

    size_wlh: the amodal box size (w, l, h); cycle_m: metres travelled per animation cycle (0 = rigid).
    """

    def __init__(self, category: str, size_wlh: tuple[float, float, float], pose: Callable[[float], Mesh],
                 cycle_m: float = 0.0) -> None:
        self.category = category
        self.size_wlh = size_wlh
        self.cycle_m = cycle_m
        self._pose = pose
        self._scale: np.ndarray | None = None
        self._cache: dict[int, Mesh] = {}

    @property
    def n_phases(self) -> int:
        return 1 if self.cycle_m <= 0 else ANIMATION_PHASES

    @property
    def meshes(self) -> tuple[Mesh, ...]:
        """Every pose, in phase order."""
        return tuple(self._phase(i) for i in range(self.n_phases))

    def mesh_at(self, distance_m: float) -> Mesh:
        """The mesh after travelling ``distance_m`` metres (the gait / pedal phase follows the distance)."""
        if self.n_phases == 1:
            return self._phase(0)
        return self._phase(int((distance_m / self.cycle_m) % 1.0 * self.n_phases) % self.n_phases)

    def _phase(self, index: int) -> Mesh:
        mesh = self._cache.get(index)
        if mesh is None:
            raw = self._pose(2 * np.pi * index / self.n_phases)
            if self._scale is None:  # one shrink factor for all poses, so limbs do not change size
                self._scale = _fit_scale(raw, self.size_wlh)
            mesh = self._cache[index] = _fit(raw, self.size_wlh, self._scale)
        return mesh


def sample_size(category: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """(w, l, h) drawn from KITTI's size statistics (normal, clipped to 2 standard deviations)."""
    mean, std = (np.array(v) for v in SIZE_STATISTICS_HWL[category])
    h, w, length = mean + std * np.clip(rng.standard_normal(3), -2, 2)
    return float(w), float(length), float(h)


def make_actor(category: str, size_wlh: tuple[float, float, float], rng: np.random.Generator) -> ActorModel:
    """The shape of one object of ``category`` with box size ``size_wlh`` (all draws happen now)."""
    w, length, h = size_wlh
    if category == "Car":
        car = _car(w, length, h, rng)
        return ActorModel(category, size_wlh, lambda _: car)
    if category == "Van":
        # KITTI's "Van" spans people carriers (a car's shape, a long glass cabin) to panel vans.
        van = _car(w, length, h, rng, belt_fraction=0.5) if rng.random() < 0.85 else _van(w, length, h, rng)
        return ActorModel(category, size_wlh, lambda _: van)
    if category == "Pedestrian":
        albedo = (rng.uniform(0.08, 0.5), rng.uniform(0.08, 0.5))
        return ActorModel(category, size_wlh, lambda p: _pedestrian(w, length, h, p, albedo), rng.uniform(1.2, 1.6))
    if category == "Cyclist":
        albedo = (rng.uniform(0.1, 0.5), rng.uniform(0.2, 0.5))
        backpack = rng.random() < 0.5
        return ActorModel(category, size_wlh, lambda p: _cyclist(p, albedo, backpack), rng.uniform(4.0, 6.0))
    raise ValueError(f"unknown category {category!r}")


def _inner_half_extent(size_wlh: tuple[float, float, float]) -> np.ndarray:
    """(l/2, w/2, h) less BOX_SLACK_M: the room the surface may fill inside its box."""
    w, length, h = size_wlh
    return np.array([length / 2 - BOX_SLACK_M, w / 2 - BOX_SLACK_M, h - BOX_SLACK_M / 2])


def _fit_scale(mesh: Mesh, size_wlh: tuple[float, float, float]) -> np.ndarray:
    """Per-axis factors (about the bottom centre) that make ``mesh`` fill the box less its slack."""
    v = mesh.vertices.astype(np.float64)
    extent = np.maximum(np.concatenate([np.abs(v[:, :2]).max(0), [v[:, 2].max()]]), 1e-6)
    return np.minimum(1.0, _inner_half_extent(size_wlh) / extent)


def _fit(mesh: Mesh, size_wlh: tuple[float, float, float], scale: np.ndarray) -> Mesh:
    """Scale by ``scale``, then clip what a pose still pokes out, so the mesh lies inside the box."""
    inner = _inner_half_extent(size_wlh)
    v = np.clip(mesh.vertices.astype(np.float64) * scale, [-inner[0], -inner[1], 0.0], inner)
    return Mesh(v.astype(np.float32), mesh.triangles, mesh.material, mesh.albedo)


def _car(w: float, length: float, h: float, rng: np.random.Generator, belt_fraction: float = 0.58) -> Mesh:
    paint = rng.uniform(0.08, 0.6)
    xf, xr = length / 2, -length / 2
    clearance, belt = 0.1 * h, belt_fraction * h
    body = prism_xz(np.array([(xr, clearance + 0.1), (xr + 0.15, clearance), (xf - 0.2, clearance),
                              (xf, clearance + 0.12), (xf, belt - 0.18), (xf - 0.9, belt), (xr + 0.1, belt),
                              (xr, belt - 0.08)]), -w / 2, w / 2, Material.PAINT, paint)
    base = (xr + 0.25, xf - 1.05)
    top = (xr + 0.25 + 0.4 * rng.uniform(0.6, 1.2), xf - 1.05 - 0.85 * rng.uniform(0.8, 1.2))
    cabin_corners = frustum((base[1] - base[0], 0.92 * w), (top[1] - top[0], 0.78 * w), belt, h,
                            top_shift_x=(top[0] + top[1] - base[0] - base[1]) / 2, x0=(base[0] + base[1]) / 2)
    glass = Material.GLASS
    cabin = hexahedron(cabin_corners, [Material.PAINT, Material.PAINT, glass, glass, glass, glass],
                       [paint, paint, 0.1, 0.1, 0.1, 0.1])
    return merge_meshes([body, cabin, *_wheels(w, length, h), *_plates_and_lights(w, length, clearance, belt)])


def _van(w: float, length: float, h: float, rng: np.random.Generator) -> Mesh:
    paint = rng.uniform(0.2, 0.65)  # vans are mostly white or light
    xf, xr = length / 2, -length / 2
    clearance, waist = 0.09 * h, 0.48 * h
    lower = prism_xz(np.array([(xr, clearance), (xf - 0.15, clearance), (xf, clearance + 0.15), (xf, waist),
                               (xr, waist)]), -w / 2, w / 2, Material.PAINT, paint)
    nose = 0.45 + 0.15 * rng.random()
    upper = prism_xz(np.array([(xr, waist), (xf - nose, waist), (xf - nose - 0.55, h), (xr, h)]),
                     -w / 2, w / 2, Material.PAINT, paint)
    slope = np.arctan2(0.55, h - waist)
    windscreen = box((0.03, 0.9 * w, (h - waist) / np.cos(slope) * 0.8), (0, 0, 0), 0.0, Material.GLASS)
    windscreen = windscreen.transformed(_pitch(-slope), [xf - nose - 0.3, 0.0, (waist + h) / 2])
    # Passenger vans are glazed along most of the upper body and at the back, panel vans only at
    # the cab.
    band_front = xf - nose - 0.35
    glazed = rng.random() < 0.5
    band_rear = xr + 0.35 if glazed else band_front - 0.9
    band_h = 0.5 * (h - waist)
    band_z = waist + 0.55 * (h - waist)
    band_x = (band_front + band_rear) / 2
    windows = [box((band_front - band_rear, 0.03, band_h), (band_x, side * (w / 2 - 0.01), band_z), 0.0, Material.GLASS)
               for side in (-1, 1)]
    if glazed:
        windows.append(box((0.03, 0.8 * w, band_h), (xr + 0.01, 0.0, band_z), 0.0, Material.GLASS))
    return merge_meshes([lower, upper, windscreen, *windows, *_wheels(w, length, h * 0.75),
                         *_plates_and_lights(w, length, clearance, waist + 0.2)])


def _pitch(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _wheels(w: float, length: float, h: float) -> list[Mesh]:
    radius = float(np.clip(0.21 * h, 0.28, 0.36))
    x = length / 2 - max(0.7, 0.2 * length)
    wheel = cylinder(radius, 0.22, Material.TIRE, segments=10, axis="y")
    return [wheel.placed(sx * x, sy * (w / 2 - 0.13), radius, 0.0) for sx in (-1, 1) for sy in (-1, 1)]


def _plates_and_lights(w: float, length: float, clearance: float, belt: float) -> list[Mesh]:
    plate_z = clearance + 0.3
    parts = [box((0.02, 0.52, 0.12), (sx * (length / 2 - 0.01), 0.0, plate_z), 0.0, Material.RETROREFLECTOR)
             for sx in (-1, 1)]
    parts += [box((0.02, 0.22, 0.12), (-length / 2 + 0.01, sy * (w / 2 - 0.2), belt - 0.12), 0.0,
                  Material.RETROREFLECTOR, 0.7) for sy in (-1, 1)]
    return parts


_LIMB_SIGNS = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                        [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]], np.float64)


def _limb(p0: np.ndarray, p1: np.ndarray, width: float, depth: float, material: Material,
          albedo: float) -> Mesh:
    """A box from point p0 to p1 (both (3,), in the x-z plane at the same y), ``width`` across y."""
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    axis = p1 - p0
    along = axis / max(float(np.linalg.norm(axis)), 1e-9)
    side = np.array([0.0, 1.0, 0.0])
    normal = np.cross(side, along)
    # Box-corner order with the limb's axis as the "height": bottom face at p0, top face at p1.
    t, u, v = _LIMB_SIGNS[:, 0:1], _LIMB_SIGNS[:, 1:2], _LIMB_SIGNS[:, 2:3]
    corners = p0 + (v + 1) / 2 * axis + t * (depth / 2) * normal + u * (width / 2) * side
    return hexahedron(corners, material, albedo)


def _pedestrian(w: float, length: float, h: float, phase: float, albedo: tuple[float, float]) -> Mesh:
    shirt, trousers = albedo
    hip_z, shoulder_z = 0.53 * h, 0.81 * h
    leg = hip_z
    swing = min(0.45, float(np.arcsin(np.clip((length / 2 - 0.08) / leg, 0.0, 1.0)))) * np.sin(phase)
    parts = [
        hexahedron(frustum((0.14 * h, 0.21 * h), (0.15 * h, 0.26 * h), hip_z - 0.03, shoulder_z),
                   Material.CLOTH, shirt),
        ellipsoid((0.06 * h, 0.055 * h, 0.07 * h), Material.SKIN, 0.3, rings=4, segments=6).placed(
            0.0, 0.0, 0.925 * h, 0.0),
    ]
    for side, sign in ((-1, 1.0), (1, -1.0)):
        hip = np.array([0.0, side * 0.05 * h, hip_z])
        foot = hip + leg * np.array([np.sin(sign * swing), 0.0, -np.cos(sign * swing)])
        parts.append(_limb(foot, hip, 0.085 * h, 0.095 * h, Material.CLOTH, trousers))
        shoulder = np.array([0.0, side * 0.145 * h, shoulder_z - 0.02 * h])
        arm_angle = -0.7 * sign * swing
        hand = shoulder + 0.37 * h * np.array([np.sin(arm_angle), 0.0, -np.cos(arm_angle)])
        parts.append(_limb(hand, shoulder, 0.055 * h, 0.065 * h, Material.CLOTH, shirt))
    return merge_meshes(parts)


def _cyclist(phase: float, albedo: tuple[float, float], backpack: bool) -> Mesh:
    """Built at real-world scale (1.75 m long, ~1.7 m tall); _fit scales it to the box."""
    clothes, frame_albedo = albedo
    r_wheel = 0.34
    parts = []
    for x in (-0.53, 0.53):  # spoked wheel: mostly see-through disc inside a solid tyre
        spokes = cylinder(r_wheel - 0.03, 0.03, Material.SPOKES, segments=12, axis="y")
        parts.append(spokes.placed(x, 0.0, r_wheel, 0.0))
        for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
            centre = np.array([x + (r_wheel - 0.025) * np.cos(angle), 0.0, r_wheel + (r_wheel - 0.025) * np.sin(angle)])
            parts.append(box((0.19, 0.045, 0.05), centre, 0.0, Material.TIRE).transformed(
                _pitch(-angle - np.pi / 2), centre - _pitch(-angle - np.pi / 2) @ centre))
    crank = np.array([0.0, 0.0, 0.3])
    seat = np.array([-0.2, 0.0, 0.92])
    bar = np.array([0.45, 0.0, 1.0])
    for p0, p1 in ((crank, seat), (crank, bar - [0.05, 0, 0.1]), (seat - [0, 0, 0.08], bar - [0.05, 0, 0.1]),
                   (np.array([-0.53, 0, r_wheel]), crank), (np.array([0.53, 0, r_wheel]), bar)):
        parts.append(_limb(p0, p1, 0.04, 0.04, Material.METAL, frame_albedo))
    parts.append(box((0.05, 0.56, 0.04), bar, 0.0, Material.METAL, frame_albedo))
    hip = seat + [0.0, 0.0, 0.06]
    shoulder = np.array([0.22, 0.0, 1.42])
    parts.append(_limb(hip, shoulder, 0.44, 0.28, Material.CLOTH, clothes))
    if backpack:  # on the rider's back, leaning with the torso
        parts.append(_limb(hip + [-0.12, 0.0, 0.18], shoulder + [-0.14, 0.0, -0.04], 0.34, 0.18, Material.CLOTH, 0.3))
    parts.append(ellipsoid((0.12, 0.11, 0.13), Material.SKIN, 0.3, rings=4, segments=6).placed(0.3, 0.0, 1.57, 0.0))
    for side, offset in ((-1, 0.0), (1, np.pi)):
        y = side * 0.12
        pedal = crank + 0.17 * np.array([np.cos(phase + offset), 0.0, np.sin(phase + offset)])
        knee = _knee(hip, pedal, 0.46, 0.47)
        parts.append(_limb(hip + [0, y, 0], knee + [0, y, 0], 0.14, 0.16, Material.CLOTH, clothes))
        parts.append(_limb(knee + [0, y, 0], pedal + [0, y, 0], 0.11, 0.12, Material.CLOTH, clothes))
        parts.append(_limb(shoulder + [0, side * 0.18, -0.02], bar + [0, side * 0.25, 0.02], 0.08, 0.09,
                           Material.CLOTH, clothes))
    return merge_meshes(parts)


def _knee(hip: np.ndarray, foot: np.ndarray, thigh: float, shin: float) -> np.ndarray:
    """The knee of a two-link leg from hip to foot, bent forwards (+x), in the x-z plane."""
    d = foot - hip
    dist = float(np.clip(np.linalg.norm(d), 1e-6, thigh + shin - 1e-6))
    a = (thigh**2 - shin**2 + dist**2) / (2 * dist)
    height = np.sqrt(max(thigh**2 - a**2, 0.0))
    unit = d / np.linalg.norm(d)
    forward = np.array([-unit[2], 0.0, unit[0]])  # unit rotated by +90 deg in x-z
    if forward[0] < 0:
        forward = -forward
    return hip + a * unit + height * forward
