"""The street's plan: a road centreline parametrised by arc length, and the terrain's height.

World frame: x, y on the ground plane, z up, metres; headings in radians about z. Lateral
offsets are positive to the left of the direction of travel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Path2D:
    """A smooth planar path sampled every ``step`` metres of arc length.

    xy: (N, 2); heading: (N,) unwrapped radians; s: (N,) arc length from the path's start.
    Queries outside [0, length] continue the end headings in straight lines.
    """

    xy: np.ndarray
    heading: np.ndarray
    s: np.ndarray
    curvature: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Signed curvature (1/m) per sample, computed once: the lane model asks for it every step.
        k = np.gradient(self.heading, self.s) if len(self.s) > 1 else np.zeros(len(self.s))
        object.__setattr__(self, "curvature", k)

    @classmethod
    def from_segments(cls, start_xy: Sequence[float], start_heading: float,
                      segments: Sequence[tuple[float, float]], step: float = 0.25) -> Path2D:
        """Chain segments ``(length, curvature)`` (curvature 1/radius, + turns left, 0 = straight).

        Each segment is cut into whole steps of about ``step`` metres, so lengths and turning
        angles come out exact.
        """
        lengths, turns = [], []
        for length, k in segments:
            n = max(1, int(round(length / step)))
            lengths.append(np.full(n, length / n))
            turns.append(np.full(n, k * length / n))
        ds, dtheta = np.concatenate(lengths), np.concatenate(turns)
        heading = start_heading + np.concatenate([[0.0], np.cumsum(dtheta)])
        mid = (heading[:-1] + heading[1:]) / 2
        # Chord of each step's arc (exact on circles): 2 sin(dtheta / 2) / dtheta * ds.
        chord = ds * np.sinc(dtheta / (2 * np.pi))
        steps = np.column_stack([np.cos(mid), np.sin(mid)]) * chord[:, None]
        xy = np.asarray(start_xy, np.float64) + np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
        return cls(xy, heading, np.concatenate([[0.0], np.cumsum(ds)]))

    @classmethod
    def through_points(cls, points: np.ndarray) -> Path2D:
        """A polyline path through (N, 2) points (headings piecewise constant)."""
        points = np.asarray(points, np.float64)
        d = np.diff(points, axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
        return cls(points, np.concatenate([heading, heading[-1:]]), s)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose_at(self, s: np.ndarray | float, lateral: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Positions (..., 2) and headings (...,) at arc lengths ``s``, shifted ``lateral`` to the left."""
        s = np.asarray(s, np.float64)
        inside = np.clip(s, 0.0, self.length)
        heading = np.interp(inside, self.s, self.heading)
        x = np.interp(inside, self.s, self.xy[:, 0])
        y = np.interp(inside, self.s, self.xy[:, 1])
        beyond = s - inside  # straight continuation past either end
        x = x + beyond * np.cos(heading) - np.asarray(lateral) * np.sin(heading)
        y = y + beyond * np.sin(heading) + np.asarray(lateral) * np.cos(heading)
        return np.stack([x, y], axis=-1), heading

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        """Signed curvature (1/m) at arc lengths ``s`` (0 beyond the ends)."""
        s = np.asarray(s, np.float64)
        return np.where((s < 0) | (s > self.length), 0.0, np.interp(s, self.s, self.curvature))

    def project(self, xy: np.ndarray, spacing_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Arc length (M,) and signed lateral offset (M,) of points (M, 2) relative to the nearest
        path sample, searching samples ``spacing_m`` apart (exact along straight stretches)."""
        xy = np.atleast_2d(np.asarray(xy, np.float64))
        step = self.s[1] - self.s[0] if len(self.s) > 1 else 1.0
        coarse = max(1, int(round(spacing_m / step)))
        ref = self.xy[::coarse]
        best = np.empty(len(xy), int)
        for start in range(0, len(xy), 4096):  # chunks keep the distance matrix small
            chunk = xy[start : start + 4096]
            d2 = ((chunk[:, None, :] - ref[None, :, :]) ** 2).sum(-1)
            best[start : start + 4096] = d2.argmin(1) * coarse
        heading = self.heading[best]
        delta = xy - self.xy[best]
        along = delta[:, 0] * np.cos(heading) + delta[:, 1] * np.sin(heading)
        lateral = -delta[:, 0] * np.sin(heading) + delta[:, 1] * np.cos(heading)
        return self.s[best] + along, lateral


@dataclass(frozen=True)
class Terrain:
    """Ground height z = slope . (x, y) + a gentle undulation, metres; the road lies on it."""

    slope: tuple[float, float]
    undulation_m: float
    wave_vectors: np.ndarray  # (K, 2) rad/m
    phases: np.ndarray  # (K,)

    @classmethod
    def random(cls, rng: np.random.Generator, max_slope: float, undulation_m: float) -> Terrain:
        grade = rng.uniform(0, max_slope)
        direction = rng.uniform(-np.pi, np.pi)
        wavelengths = rng.uniform(40.0, 120.0, 3)
        angles = rng.uniform(-np.pi, np.pi, 3)
        waves = (2 * np.pi / wavelengths)[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
        return cls((grade * np.cos(direction), grade * np.sin(direction)), undulation_m, waves,
                   rng.uniform(0, 2 * np.pi, 3))

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Ground z at (x, y), any matching shapes."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        z = self.slope[0] * x + self.slope[1] * y
        for (kx, ky), phase in zip(self.wave_vectors, self.phases, strict=True):
            z = z + self.undulation_m / len(self.phases) * np.sin(kx * x + ky * y + phase)
        return z

    def gradient(self, x: float, y: float) -> tuple[float, float]:
        """(dz/dx, dz/dy) at one point."""
        dx = float(self.slope[0])
        dy = float(self.slope[1])
        for (kx, ky), phase in zip(self.wave_vectors, self.phases, strict=True):
            c = self.undulation_m / len(self.phases) * np.cos(kx * x + ky * y + phase)
            dx += c * kx
            dy += c * ky
        return dx, dy


@dataclass(frozen=True)
class StreetLayout:
    """What the world builder, the motion models and the scenario share about the street.

    road_half_width: centreline to curb; the ego drives in the right lane, cars park along the curbs.
    openings: per side (-1 right, +1 left), arc-length intervals without curb or buildings (side
    streets, driveways). crossings: arc lengths of zebra crossings.
    """

    road: Path2D
    terrain: Terrain
    road_half_width: float
    sidewalk_width: float
    curb_height: float
    lane_width: float
    openings: dict[int, tuple[tuple[float, float], ...]]
    crossings: tuple[float, ...]

    def in_opening(self, side: int, s: np.ndarray) -> np.ndarray:
        """(N,) bool: arc lengths ``s`` that fall in an opening on ``side``."""
        s = np.asarray(s, np.float64)
        mask = np.zeros(s.shape, bool)
        for a, b in self.openings.get(side, ()):
            mask |= (s >= a) & (s <= b)
        return mask

    def surface_height(self, xy: np.ndarray) -> np.ndarray:
        """(N,) z of the walkable surface at points (N, 2): the terrain, plus the curb on sidewalks."""
        xy = np.atleast_2d(np.asarray(xy, np.float64))
        s, lateral = self.road.project(xy)
        side = np.where(lateral >= 0, 1, -1)
        on_walk = (np.abs(lateral) >= self.road_half_width) & (np.abs(lateral) <= self.road_half_width
                                                              + self.sidewalk_width + 6.0)
        on_walk &= ~np.where(side > 0, self.in_opening(1, s), self.in_opening(-1, s))
        return self.terrain.height(xy[:, 0], xy[:, 1]) + np.where(on_walk, self.curb_height, 0.0)

    def parking_offset(self, side: int) -> float:
        """Lateral offset of a parked car's centre on ``side`` (+1 left, -1 right)."""
        return side * (self.road_half_width - 1.1)

    def lane_offset(self, side: int) -> float:
        """Lateral offset of the driving lane centre; side -1 is with the ego, +1 oncoming."""
        return side * self.lane_width / 2

    def sidewalk_offset(self, side: int, fraction: float = 0.5) -> float:
        """Lateral offset ``fraction`` of the way across the sidewalk on ``side``."""
        return side * (self.road_half_width + fraction * self.sidewalk_width)
