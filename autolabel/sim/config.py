"""Every default of the LiDAR simulator, in one nested dataclass per concern.

Units: metres, seconds, degrees where a name says ``_deg``, metres per second for speeds.
Build from a mapping with ``autolabel.config.config_from_dict(SimConfig, {...})`` so an
unknown key is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autolabel.data.types import CATEGORIES
from autolabel.errors import ConfigError


@dataclass(frozen=True)
class SensorConfig:
    """A Velodyne HDL-64E as mounted on the KITTI car.

    The 64 lasers come in two blocks of 32, the upper one spaced more finely (about 1/3 deg)
    than the lower one (about 1/2 deg), as in the HDL-64E's factory calibration.
    """

    upper_block_deg: tuple[float, float] = (2.0, -8.33)
    lower_block_deg: tuple[float, float] = (-8.83, -24.8)
    beams_per_block: int = 32
    azimuth_step_deg: float = 0.17
    """2118 firings per laser and 10 Hz revolution (KITTI's fullest rings hold ~2150 points)."""
    mount_height_m: float = 1.73
    frame_rate_hz: float = 10.0
    max_range_m: float = 120.0
    min_range_m: float = 2.0
    range_noise_m: float = 0.02
    dropout: float = 0.02
    """Probability that a return is lost for no geometric reason."""
    detection_range_m: float = 90.0
    """Range at which half the returns of a grey (albedo 0.3) head-on surface are lost."""
    reflectance_falloff_m: float = 32.0
    """Range at which the recorded reflectance has fallen to half (KITTI's is not range-corrected)."""
    reflectance_noise: float = 0.03
    beam_azimuth_jitter_deg: float = 0.08
    """Per-laser azimuth offset spread (a fixed calibration per sensor, like rotCorrection)."""
    ego_body: tuple[tuple[float, float, float, float, float, float], ...] = (
        (-1.3, 0.9, -0.95, 0.95, -1.73, -0.45),  # roof under the sensor rack, 1.28 m above the road
        (0.9, 2.2, -0.95, 0.95, -1.73, -0.78),  # bonnet
        (-2.9, -1.3, -0.95, 0.95, -1.73, -0.9),  # tailgate and boot
    )
    """The ego car as boxes (x0, x1, y0, y1, z0, z1) in the sensor frame: the lowest lasers hit it
    ahead and behind, so like KITTI's the sweep has no ground within about 4-5 m fore and aft."""


@dataclass(frozen=True)
class WorldConfig:
    """The static street scene: road, curbs, sidewalks, buildings, poles and vegetation."""

    road_half_width_m: tuple[float, float] = (5.8, 8.0)
    sidewalk_width_m: tuple[float, float] = (2.0, 4.5)
    curb_height_m: tuple[float, float] = (0.10, 0.16)
    max_slope: float = 0.02
    """Largest ground grade (rise over run) of the terrain plane."""
    undulation_m: float = 0.05
    ground_cell_m: float = 2.0
    building_setback_m: tuple[float, float] = (0.0, 3.5)
    building_frontage_m: tuple[float, float] = (8.0, 30.0)
    building_height_m: tuple[float, float] = (5.0, 18.0)
    building_gap_probability: float = 0.15
    """Chance that a building is followed by an open gap (side street, yard, parking)."""
    pole_spacing_m: tuple[float, float] = (15.0, 40.0)
    tree_spacing_m: tuple[float, float] = (6.0, 16.0)
    tree_stretch_probability: float = 0.6
    hedge_probability: float = 0.45
    parked_spacing_m: tuple[float, float] = (0.6, 3.0)
    parking_occupancy: float = 0.4
    """Fraction of the parking lanes' length occupied by stretches of parked vehicles."""
    parked_van_fraction: float = 0.0
    """Share of parked vehicles that are vans. KITTI parks vans as often as cars, but parked in a
    row a van shows only its top above the cars in front; KITTI sequence 0000's vans at 20-30 m
    show 368 points, so by default vans are moving traffic (see autolabel.sim.realism)."""
    margin_m: float = 130.0
    """Scene extent beyond the ego's route (the sensor sees up to 120 m)."""
    back_buildings_per_100m: float = 4.0
    """Buildings behind the street's front row, per 100 m and side: they close the views through
    gaps, side streets and corners, as a city does."""


@dataclass(frozen=True)
class EgoConfig:
    """The ego vehicle's route and driving (driving, turning, stopping)."""

    cruise_speed: tuple[float, float] = (4.0, 11.0)
    stationary_probability: float = 0.15
    """Chance the ego waits the whole sequence (at a light), as in several KITTI sequences."""
    stop_probability: float = 0.5
    """Chance of a red light or zebra crossing ahead that the ego stops at."""
    zebra_probability: float = 0.3
    """Chance that a stop is a zebra crossing with pedestrians crossing in front of the ego."""
    turn_probability: float = 0.4
    turn_radius_m: tuple[float, float] = (14.0, 40.0)
    turn_angle_deg: tuple[float, float] = (20.0, 90.0)
    acceleration: float = 1.5
    deceleration: float = 2.5
    lateral_accel: float = 2.0
    """Ego slows so that speed^2 / radius stays below this in curves."""


@dataclass(frozen=True)
class TrafficConfig:
    """Road users: how many of each kind are placed along the route, and how they are labelled."""

    categories: tuple[str, ...] = CATEGORIES
    """Categories that are placed as moving objects and labelled. Parked vehicles are always
    placed as scenery; they are labelled only when their category is listed."""
    vehicles_per_100m: float = 1.5
    """Moving cars and vans per 100 m of each driving lane."""
    van_fraction: float = 0.35
    cyclists_per_100m: float = 0.8
    turning_fraction: float = 0.3
    """Chance that a moving vehicle turns off into a side street on its way."""
    pedestrian_groups_per_100m: float = 1.2
    """Groups (1-4 people) per 100 m of each sidewalk."""
    group_size: tuple[int, int] = (1, 4)
    standing_fraction: float = 0.45
    crossing_pedestrians: tuple[int, int] = (1, 5)
    """People crossing at a zebra crossing, when the scenario has one."""
    lane_width_m: float = 3.3
    label_range_m: float = 70.0
    """Objects farther than this from the sensor get no box in that frame."""
    label_fov_deg: float = 360.0
    """Horizontal field of view (centred on +x) inside which objects are labelled; KITTI's
    own labels cover the front camera's ~90 deg."""


@dataclass(frozen=True)
class SimConfig:
    """A whole simulated sequence."""

    n_frames: int = 100
    sensor: SensorConfig = field(default_factory=SensorConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ConfigError(f"n_frames must be >= 1, got {self.n_frames}")
        unknown = [c for c in self.traffic.categories if c not in CATEGORIES]
        if unknown:
            raise ConfigError(f"unknown categories {unknown}; expected some of {CATEGORIES}")
