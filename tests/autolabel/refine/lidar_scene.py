"""One ray-cast sweep of parked cars on flat ground, with each car's true box: the simulator's
HDL-64 (autolabel.sim) at the origin, 1.73 m above the road, no motion.

Shared by the cluster-box tests and the review page's browser tests (which pad it to 120k points).
"""

from __future__ import annotations

import numpy as np

from autolabel.sim.actors import make_actor
from autolabel.sim.config import SensorConfig
from autolabel.sim.materials import Material
from autolabel.sim.mesh import box, empty_mesh, merge_meshes
from autolabel.sim.sensor import Lidar, MeshScene

GROUND_Z = -SensorConfig().mount_height_m
CAR_WLH = (1.8, 4.3, 1.5)
# (x, y, yaw): well-sampled cars 8-15 m away, turned every which way.
PARKED_CARS = ((10.0, 3.0, 0.6), (-9.0, -6.0, -1.2), (4.0, -11.0, 2.4), (13.0, -2.5, 0.0))


def parked_car_boxes(cars: tuple[tuple[float, float, float], ...] = PARKED_CARS) -> np.ndarray:
    """(K, 7) true boxes (x, y, z, w, l, h, yaw) of ``cars``, LiDAR frame."""
    w, length, h = CAR_WLH
    return np.array([[x, y, GROUND_Z + h / 2, w, length, h, yaw] for x, y, yaw in cars])


def parked_car_sweep(cars: tuple[tuple[float, float, float], ...] = PARKED_CARS, seed: int = 0) -> np.ndarray:
    """(N, 4) float32 x y z reflectance: one sweep of ``cars`` on a 200 m square of asphalt."""
    rng = np.random.default_rng(seed)
    ground = box((200.0, 200.0, 0.2), centre=(0.0, 0.0, GROUND_Z - 0.1), material=Material.ASPHALT)
    meshes = [ground]
    for x, y, yaw in cars:
        meshes.append(make_actor("Car", CAR_WLH, rng).mesh_at(0.0).placed(x, y, GROUND_Z, yaw))
    lidar = Lidar(SensorConfig(), calibration_seed=seed)
    return lidar.sweep(MeshScene(merge_meshes(meshes)), MeshScene(empty_mesh()), np.eye(4), rng)
