"""The LiDAR: beam pattern, ray casting against the scene, range noise, dropout and reflectance.

Sensor frame = the LiDAR frame (x forward, y left, z up, metres), origin at the optical centre.
One sweep fires every laser at every azimuth step; a ray's first hit in the static scene or
among the moving objects becomes a point unless the return is lost (random dropout, glass,
foliage, spokes, or a weak echo from a dark, far or grazing surface). Recorded reflectance
falls with range and incidence as in KITTI's (uncorrected) intensity channel, quantised to 0.01.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from autolabel.sim.config import SensorConfig
from autolabel.sim.materials import material_lookup_tables
from autolabel.sim.mesh import Mesh

_GREY_ALBEDO = 0.3


@dataclass(frozen=True)
class BeamPattern:
    """directions: (3, 64 * n_azimuth) float32 unit vectors in the sensor frame, laser-major
    (ray = laser * n_azimuth + azimuth step), stored as rows x, y, z so rotating them needs no
    BLAS call (tall-skinny matmuls thrash OpenBLAS threads on small machines);
    elevation_deg: (64,) per laser; n_azimuth: firings per laser and sweep."""

    directions: np.ndarray
    elevation_deg: np.ndarray
    n_azimuth: int


def beam_pattern(config: SensorConfig, calibration_seed: int = 0) -> BeamPattern:
    """The HDL-64E firing pattern: two blocks of lasers, ``360 / azimuth_step`` firings each.

    Each laser has a small fixed azimuth offset (a sensor's calibration, drawn once from
    ``calibration_seed``) so that rings do not line up in perfect columns.
    """
    elevation = np.concatenate([np.linspace(*config.upper_block_deg, config.beams_per_block),
                                np.linspace(*config.lower_block_deg, config.beams_per_block)])
    n_azimuth = int(round(360.0 / config.azimuth_step_deg))
    jitter = np.random.default_rng(calibration_seed).uniform(-1, 1, len(elevation)) * config.beam_azimuth_jitter_deg
    azimuth = np.radians(np.arange(n_azimuth)[None, :] * config.azimuth_step_deg + jitter[:, None])
    el = np.radians(elevation)[:, None]
    directions = np.stack([(np.cos(el) * np.cos(azimuth)).ravel(), (np.cos(el) * np.sin(azimuth)).ravel(),
                           np.broadcast_to(np.sin(el), azimuth.shape).ravel()])
    return BeamPattern(np.ascontiguousarray(directions, np.float32), elevation, n_azimuth)


def _blocked_by_boxes(directions: np.ndarray, boxes: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """(R,) bool: rays from the origin along (3, R) directions that cross any axis-aligned box
    (x0, x1, y0, y1, z0, z1) (slab test)."""
    blocked = np.zeros(directions.shape[1], bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / directions.astype(np.float64)
        for bounds in boxes:
            near, far = np.zeros(directions.shape[1]), np.full(directions.shape[1], np.inf)
            for axis in range(3):
                t0 = bounds[2 * axis] * inverse[axis]
                t1 = bounds[2 * axis + 1] * inverse[axis]
                near = np.maximum(near, np.nan_to_num(np.minimum(t0, t1), nan=-np.inf))
                far = np.minimum(far, np.nan_to_num(np.maximum(t0, t1), nan=np.inf))
            blocked |= near <= far
    return blocked


def _rotate(rotation: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """rotation (3, 3) applied to (3, N) row-stored vectors -> (3, N) float32."""
    r = rotation.astype(np.float32)
    return np.stack([r[k, 0] * vectors[0] + r[k, 1] * vectors[1] + r[k, 2] * vectors[2] for k in range(3)])


class MeshScene:
    """An open3d ray-casting scene over one Mesh, remembering each triangle's material and albedo."""

    def __init__(self, mesh: Mesh) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        self.empty = mesh.n_triangles == 0
        # One dummy entry when empty, so lookups of (masked-out) misses stay in bounds.
        self.material = mesh.material if not self.empty else np.zeros(1, np.uint8)
        self.albedo = mesh.albedo if not self.empty else np.zeros(1, np.float32)
        if not self.empty:
            self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                                     o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))

    def cast(self, rays: o3d.core.Tensor, n_rays: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances (R,) (inf = miss), unit normals (R, 3) and triangle ids (R,) for rays (R, 6)."""
        if self.empty:
            return np.full(n_rays, np.inf, np.float32), np.zeros((n_rays, 3), np.float32), np.zeros(n_rays, np.uint32)
        hits = self.scene.cast_rays(rays)
        distance = hits["t_hit"].numpy()
        triangle = np.where(np.isfinite(distance), hits["primitive_ids"].numpy(), 0)
        return distance, hits["primitive_normals"].numpy(), triangle


class Lidar:
    """Casts sweeps from a pose into a static and a moving part of the scene."""

    def __init__(self, config: SensorConfig, calibration_seed: int = 0) -> None:
        self.config = config
        self.pattern = beam_pattern(config, calibration_seed)
        self._materials = material_lookup_tables()
        # The ego's own body is fixed in the sensor frame: the rays it blocks never leave.
        self._free = np.flatnonzero(~_blocked_by_boxes(self.pattern.directions, config.ego_body))
        self._position = np.full(self.pattern.directions.shape[1], -1)
        self._position[self._free] = np.arange(len(self._free))

    def sweep(self, static: MeshScene, moving: MeshScene, pose: np.ndarray, rng: np.random.Generator,
              moving_spheres: np.ndarray | None = None) -> np.ndarray:
        """(N, 4) float32 points x y z reflectance in the sensor frame.

        pose: (4, 4) sensor-to-world transform. static / moving: the scene parts; casting against
        both and keeping the nearer hit avoids rebuilding the static BVH every frame.
        moving_spheres: (K, 4) world centres and radii bounding the moving objects; only rays
        that pass near one are cast against ``moving`` (all rays when None).
        """
        cfg = self.config
        # Each sweep starts at a random azimuth: the spinning head is not synchronised to frames.
        spin = rng.uniform(0, np.radians(cfg.azimuth_step_deg))
        c, s = np.cos(spin), np.sin(spin)
        spun = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        local = _rotate(spun, self.pattern.directions[:, self._free])
        world = _rotate(pose[:3, :3], local)
        n_rays = local.shape[1]
        rays_np = np.empty((n_rays, 6), np.float32)
        rays_np[:, :3] = pose[:3, 3]
        rays_np[:, 3:] = world.T
        distance, normal, triangle = static.cast(o3d.core.Tensor(rays_np), n_rays)
        material = static.material[triangle]
        albedo = static.albedo[triangle]
        if not moving.empty:
            subset = self._rays_near(moving_spheres, pose, spin) if moving_spheres is not None else np.arange(n_rays)
            if len(subset):
                t_moving, n_moving, tri_moving = moving.cast(o3d.core.Tensor(rays_np[subset]), len(subset))
                nearer = t_moving < distance[subset]
                ids = subset[nearer]
                distance[ids] = t_moving[nearer]
                normal[ids] = n_moving[nearer]
                material[ids] = moving.material[tri_moving[nearer]]
                albedo[ids] = moving.albedo[tri_moving[nearer]]
        hit = np.flatnonzero((distance <= cfg.max_range_m) & (distance >= cfg.min_range_m))
        cos_incidence = np.abs(normal[hit, 0] * world[0, hit] + normal[hit, 1] * world[1, hit]
                               + normal[hit, 2] * world[2, hit])
        return self._returns(local[:, hit], distance[hit], material[hit], albedo[hit], cos_incidence, rng)

    def _rays_near(self, spheres: np.ndarray, pose: np.ndarray, spin: float) -> np.ndarray:
        """Sorted indices (among the rays the ego's body leaves free) of the rays whose azimuth and
        elevation windows cover any sphere (K, 4)."""
        if len(spheres) == 0:
            return np.zeros(0, np.int64)
        centre = (spheres[:, :3] - pose[:3, 3]) @ pose[:3, :3]  # into the sensor frame (K, 3)
        distance = np.linalg.norm(centre, axis=1)
        margin = np.radians(0.5 + 2 * self.config.beam_azimuth_jitter_deg)
        half = np.arcsin(np.clip(spheres[:, 3] / np.maximum(distance, 1e-6), 0.0, 1.0)) + margin
        azimuth = np.arctan2(centre[:, 1], centre[:, 0]) - spin
        elevation = np.arcsin(np.clip(centre[:, 2] / np.maximum(distance, 1e-6), -1.0, 1.0))
        beam_elevation = np.radians(self.pattern.elevation_deg)
        step = np.radians(self.config.azimuth_step_deg)
        n_az = self.pattern.n_azimuth
        chosen = []
        for k in range(len(spheres)):
            inside = distance[k] <= spheres[k, 3]
            beams = np.flatnonzero(inside | (np.abs(beam_elevation - elevation[k]) <= half[k]))
            if inside or half[k] >= np.pi:
                columns = np.arange(n_az)
            else:
                columns = np.arange(int(np.floor((azimuth[k] - half[k]) / step)),
                                    int(np.ceil((azimuth[k] + half[k]) / step)) + 1) % n_az
            chosen.append((beams[:, None] * n_az + columns[None, :]).ravel())
        selected = np.zeros(len(self._position), bool)
        for indices in chosen:
            selected[indices] = True
        positions = self._position[selected]
        return positions[positions >= 0]

    def _returns(self, directions: np.ndarray, distance: np.ndarray, material: np.ndarray, albedo: np.ndarray,
                 cos_incidence: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Apply loss, range noise and the reflectance model to the hits; (N, 4) float32.

        directions: (3, N) sensor-frame unit vectors of the hit rays; distance: (N,) metres.
        """
        cfg = self.config
        tables = self._materials
        f32 = np.float32
        echo = albedo * np.where(tables.retro[material], f32(1.0), f32(0.25) + f32(0.75) * cos_incidence)
        # A weaker echo is lost at a shorter range: the half-loss range scales with sqrt(echo), so
        # (distance / half_range)^6 = (distance^2 * grey / (detection_range^2 * echo))^3.
        ratio2 = distance * distance * f32(_GREY_ALBEDO / cfg.detection_range_m**2) / np.maximum(echo, f32(1e-3))
        keep_probability = (f32(1 - cfg.dropout) * (1 - tables.dropout[material])
                            * (1 - tables.specular[material] * (1 - cos_incidence))
                            / (1 + ratio2 * ratio2 * ratio2))
        keep = rng.random(len(distance), dtype=np.float32) < keep_probability
        directions, distance, material, echo = directions[:, keep], distance[keep], material[keep], echo[keep]
        n = len(distance)
        sigma = f32(cfg.range_noise_m) + tables.noise_m[material]
        measured = distance + rng.standard_normal(n, dtype=np.float32) * sigma
        relative = distance / f32(cfg.reflectance_falloff_m)
        noise = rng.standard_normal(n, dtype=np.float32) * f32(cfg.reflectance_noise)
        reflectance = echo / (1 + relative * relative) + noise
        points = np.empty((n, 4), np.float32)
        points[:, 0] = directions[0] * measured
        points[:, 1] = directions[1] * measured
        points[:, 2] = directions[2] * measured
        points[:, 3] = np.round(np.clip(reflectance, 0.0, 1.0), 2)
        return points
