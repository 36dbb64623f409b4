"""Triangle meshes with a material and an albedo per triangle, and the primitives scenes are built of.

Coordinates are metres in whatever frame the caller builds in (an object's own frame: x along
its heading, y to its left, z up, bottom at z = 0; or the world frame). Winding is not used:
the sensor takes the absolute cosine of the incidence angle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.sim.materials import Material, default_albedo

# Faces of a hexahedron whose corners follow autolabel.geometry.box_corners' order:
# bottom (+x+y, +x-y, -x-y, -x+y), then the top face in the same order.
HEX_FACES = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [3, 0, 4, 7]])
"""Face order: bottom, top, front (+x), back (-x), right (-y), left (+y)."""
_UNIT_CORNERS = np.array(
    [[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1], [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]],
    dtype=np.float64,
) / 2


@dataclass(frozen=True)
class Mesh:
    """vertices (V, 3) float32; triangles (T, 3) int32; material (T,) uint8; albedo (T,) float32."""

    vertices: np.ndarray
    triangles: np.ndarray
    material: np.ndarray
    albedo: np.ndarray

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> Mesh:
        """The mesh moved rigidly: v -> rotation @ v + translation."""
        vertices = self.vertices @ np.asarray(rotation, np.float32).T + np.asarray(translation, np.float32)
        return Mesh(vertices.astype(np.float32), self.triangles, self.material, self.albedo)

    def placed(self, x: float, y: float, z: float, yaw: float) -> Mesh:
        """The mesh turned by yaw about z, then moved to (x, y, z)."""
        return self.transformed(rotation_z(yaw), np.array([x, y, z]))


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_y(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about y (positive tips +x down towards -z)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _mesh(vertices: np.ndarray, triangles: np.ndarray, material: Material | np.ndarray,
          albedo: float | np.ndarray | None) -> Mesh:
    n = len(triangles)
    if isinstance(material, Material | int):
        materials = np.full(n, int(material), np.uint8)
        albedo = default_albedo(Material(material)) if albedo is None else albedo
    else:
        materials = np.asarray(material, np.uint8)
        albedo = np.array([default_albedo(Material(m)) for m in materials]) if albedo is None else albedo
    albedos = np.broadcast_to(np.asarray(albedo, np.float32), (n,)).copy()
    return Mesh(np.asarray(vertices, np.float32), np.asarray(triangles, np.int32), materials, albedos)


def empty_mesh() -> Mesh:
    """A mesh with no triangles."""
    return _mesh(np.zeros((0, 3)), np.zeros((0, 3)), Material.ASPHALT, 0.0)


def merge_meshes(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh holding all triangles of ``meshes``."""
    meshes = [m for m in meshes if m.n_triangles]
    if not meshes:
        return empty_mesh()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]).astype(np.int32),
        np.concatenate([m.material for m in meshes]),
        np.concatenate([m.albedo for m in meshes]),
    )


def hexahedron(corners: np.ndarray, material: Material | Sequence[Material],
               albedo: float | Sequence[float] | None = None) -> Mesh:
    """A six-faced solid from 8 corners (box_corners order); material/albedo: one, or one per face
    in HEX_FACES order (bottom, top, front, back, right, left)."""
    quads = HEX_FACES
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    if isinstance(material, Material | int):
        return _mesh(corners, triangles, material, albedo)
    per_face = np.asarray(material, np.uint8)
    albedo_faces = None if albedo is None else np.tile(np.asarray(albedo, np.float32), 2)
    return _mesh(corners, triangles, np.tile(per_face, 2), albedo_faces)


def box(size_lwh: Sequence[float], centre: Sequence[float] = (0.0, 0.0, 0.0), yaw: float = 0.0,
        material: Material | Sequence[Material] = Material.FACADE,
        albedo: float | Sequence[float] | None = None) -> Mesh:
    """An axis-aligned box of size (l along x, w along y, h along z) turned by yaw, centred at ``centre``."""
    corners = _UNIT_CORNERS * np.asarray(size_lwh, np.float64)
    corners = corners @ rotation_z(yaw).T + np.asarray(centre, np.float64)
    return hexahedron(corners, material, albedo)


def frustum(bottom_lw: Sequence[float], top_lw: Sequence[float], z0: float, z1: float,
            top_shift_x: float = 0.0, x0: float = 0.0) -> np.ndarray:
    """(8, 3) corners of a box-order hexahedron with a bottom rectangle at z0 and a (smaller,
    shifted by ``top_shift_x``) top rectangle at z1, centred at x0; for cabins and torsos."""
    bottom = _UNIT_CORNERS[:4, :2] * np.asarray(bottom_lw)
    top = _UNIT_CORNERS[4:, :2] * np.asarray(top_lw) + [top_shift_x, 0.0]
    corners = np.zeros((8, 3))
    corners[:4, :2], corners[:4, 2] = bottom, z0
    corners[4:, :2], corners[4:, 2] = top, z1
    corners[:, 0] += x0
    return corners


def prism_xz(profile_xz: np.ndarray, y_min: float, y_max: float, material: Material,
             albedo: float | None = None, cap_material: Material | None = None) -> Mesh:
    """A convex polygon (K, 2) in the x-z plane, in order around its boundary, extruded over [y_min, y_max].

    The two caps (the sides of a car body) take ``cap_material`` when given.
    """
    profile = np.asarray(profile_xz, np.float64)
    k = len(profile)
    left = np.column_stack([profile[:, 0], np.full(k, y_max), profile[:, 1]])
    right = np.column_stack([profile[:, 0], np.full(k, y_min), profile[:, 1]])
    vertices = np.concatenate([left, right])
    i = np.arange(k)
    j = (i + 1) % k
    walls = np.concatenate([np.column_stack([i, j, j + k]), np.column_stack([i, j + k, i + k])])
    fan = np.column_stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)])
    caps = np.concatenate([fan, fan + k])
    materials = np.concatenate([np.full(len(walls), int(material)),
                                np.full(len(caps), int(cap_material if cap_material is not None else material))])
    albedos = None if albedo is None else np.full(len(materials), albedo)
    return _mesh(vertices, np.concatenate([walls, caps]), materials, albedos)


def cylinder(radius: float, length: float, material: Material, albedo: float | None = None,
             segments: int = 8, axis: str = "z") -> Mesh:
    """A closed cylinder centred at the origin along ``axis`` ('z' upright, 'y' for wheels)."""
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    profile_axis = np.concatenate([np.column_stack([ring, np.full(segments, -length / 2)]),
                                   np.column_stack([ring, np.full(segments, length / 2)])])
    i = np.arange(segments)
    j = (i + 1) % segments
    walls = np.concatenate([np.column_stack([i, j, j + segments]), np.column_stack([i, j + segments, i + segments])])
    fan = np.column_stack([np.zeros(segments - 2, int), np.arange(1, segments - 1), np.arange(2, segments)])
    triangles = np.concatenate([walls, fan, fan + segments])
    if axis == "y":
        profile_axis = profile_axis[:, [0, 2, 1]]
    return _mesh(profile_axis, triangles, material, albedo)


def ellipsoid(radii: Sequence[float], material: Material, albedo: float | None = None,
              rings: int = 5, segments: int = 8, jitter: float = 0.0,
              rng: np.random.Generator | None = None) -> Mesh:
    """A UV ellipsoid centred at the origin; ``jitter`` (fraction of the radius) roughens it (foliage)."""
    polar = np.linspace(0, np.pi, rings + 1)[1:-1]
    azimuth = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    unit = np.column_stack([(np.sin(p) * np.cos(a)).ravel(), (np.sin(p) * np.sin(a)).ravel(), np.cos(p).ravel()])
    unit = np.concatenate([unit, [[0, 0, 1], [0, 0, -1]]])
    if jitter and rng is not None:
        unit = unit * (1 + jitter * rng.uniform(-1, 1, (len(unit), 1)))
    grid = np.arange((rings - 1) * segments).reshape(rings - 1, segments)
    nxt = np.roll(grid, -1, axis=1)
    quads = [np.column_stack([grid[:-1].ravel(), nxt[:-1].ravel(), nxt[1:].ravel()]),
             np.column_stack([grid[:-1].ravel(), nxt[1:].ravel(), grid[1:].ravel()])]
    top, bottom = len(unit) - 2, len(unit) - 1
    caps = [np.column_stack([np.full(segments, top), grid[0], nxt[0]]),
            np.column_stack([np.full(segments, bottom), grid[-1], nxt[-1]])]
    return _mesh(unit * np.asarray(radii), np.concatenate(quads + caps), material, albedo)


def ribbon(edge_a: np.ndarray, edge_b: np.ndarray, material: Material, albedo: float | None = None) -> Mesh:
    """Quads between two polylines (N, 3) of equal length: curb faces, sidewalks, lane paint."""
    n = len(edge_a)
    i = np.arange(n - 1)
    triangles = np.concatenate([np.column_stack([i, i + 1, i + 1 + n]), np.column_stack([i, i + 1 + n, i + n])])
    return _mesh(np.concatenate([edge_a, edge_b]), triangles, material, albedo)
