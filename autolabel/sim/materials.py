"""Surface materials: how each kind of surface returns a laser pulse.

Every triangle of the simulated scene carries a material id and an albedo. The albedo sets the
recorded reflectance; the material adds what albedo cannot: glass and foliage let many pulses
through (returns lost), foliage and glass scatter the range, retro-reflectors (number plates,
road signs, lane paint) saturate the reflectance channel as they do on real KITTI sweeps.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Material(IntEnum):
    """Material ids stored per triangle (uint8)."""

    ASPHALT = 0
    TERRAIN = 1
    CONCRETE = 2  # sidewalks, curbs
    LANE_PAINT = 3
    FACADE = 4
    GLASS = 5
    METAL = 6  # poles, bike frames
    FOLIAGE = 7
    BARK = 8
    PAINT = 9  # vehicle bodies
    TIRE = 10
    RETROREFLECTOR = 11  # number plates, signs, rear lights
    CLOTH = 12
    SKIN = 13
    SPOKES = 14  # bicycle wheels: mostly empty space
    WINDOW = 15  # building glazing: pulses return from the pane or the room behind it


class MaterialProperties(NamedTuple):
    """albedo: typical albedo in [0, 1]; extra_dropout: added loss probability;
    extra_noise_m: added range noise sigma; retro: reflectance does not fall with incidence;
    specular: share of returns lost at grazing incidence (clear-coated paint and glass mirror
    the pulse away), scaled by 1 - cos(incidence)."""

    albedo: float
    extra_dropout: float
    extra_noise_m: float
    retro: bool
    specular: float = 0.0


# Calibrated against KITTI sequence 0000 (benchmarks/bench_simulator.py prints the comparison): car
# paint loses many oblique returns (clear coat mirrors them away, dark and metallic paints echo
# weakly), which is why real car point clouds are patchy.
MATERIAL_PROPERTIES: dict[Material, MaterialProperties] = {
    Material.ASPHALT: MaterialProperties(0.30, 0.00, 0.00, False),
    Material.TERRAIN: MaterialProperties(0.28, 0.02, 0.01, False),
    Material.CONCRETE: MaterialProperties(0.36, 0.00, 0.00, False),
    Material.LANE_PAINT: MaterialProperties(0.65, 0.00, 0.00, True),
    Material.FACADE: MaterialProperties(0.35, 0.01, 0.00, False),
    Material.GLASS: MaterialProperties(0.10, 0.40, 0.08, False, 0.5),
    Material.METAL: MaterialProperties(0.40, 0.05, 0.00, False, 0.3),
    Material.FOLIAGE: MaterialProperties(0.30, 0.30, 0.12, False),
    Material.BARK: MaterialProperties(0.25, 0.00, 0.01, False),
    Material.PAINT: MaterialProperties(0.35, 0.15, 0.00, False, 0.7),
    Material.TIRE: MaterialProperties(0.06, 0.10, 0.00, False),
    Material.RETROREFLECTOR: MaterialProperties(0.95, 0.00, 0.00, True),
    Material.CLOTH: MaterialProperties(0.30, 0.03, 0.01, False),
    Material.SKIN: MaterialProperties(0.35, 0.03, 0.00, False),
    Material.SPOKES: MaterialProperties(0.35, 0.80, 0.02, False),
    Material.WINDOW: MaterialProperties(0.15, 0.25, 0.15, False, 0.3),
}


class MaterialTables(NamedTuple):
    """Per-material arrays indexed by material id (float32, except retro: bool)."""

    dropout: np.ndarray
    noise_m: np.ndarray
    retro: np.ndarray
    specular: np.ndarray


def material_lookup_tables() -> MaterialTables:
    """MATERIAL_PROPERTIES as arrays, for vectorised lookups by material id."""
    n = max(MATERIAL_PROPERTIES) + 1
    tables = MaterialTables(np.zeros(n, np.float32), np.zeros(n, np.float32), np.zeros(n, bool),
                            np.zeros(n, np.float32))
    for material, props in MATERIAL_PROPERTIES.items():
        tables.dropout[material] = props.extra_dropout
        tables.noise_m[material] = props.extra_noise_m
        tables.retro[material] = props.retro
        tables.specular[material] = props.specular
    return tables


def default_albedo(material: Material) -> float:
    """The material's typical albedo."""
    return MATERIAL_PROPERTIES[material].albedo
