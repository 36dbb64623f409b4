"""fit_cluster_box against the true boxes of cars ray-cast by the simulator's HDL-64."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.refine.cluster_box import ClusterBoxConfig, NoClusterError, fit_cluster_box
from tests.autolabel.refine.lidar_scene import GROUND_Z, parked_car_boxes, parked_car_sweep

CENTRE_TOLERANCE_M = 0.3
YAW_TOLERANCE_DEG = 10.0


@pytest.fixture(scope="module")
def sweep() -> np.ndarray:
    return parked_car_sweep()


def _yaw_error_deg(fitted: float, truth: float) -> float:
    """A sweep cannot tell a car's front from its back: compare headings modulo pi."""
    return float(np.degrees(abs((fitted - truth + np.pi / 2) % np.pi - np.pi / 2)))


@pytest.mark.parametrize("offset", [(0.0, 0.0), (1.2, 0.4), (-1.4, -0.5)], ids=["centre", "front-left", "rear-right"])
def test_every_parked_car_is_boxed_within_tolerance_wherever_it_is_clicked(
    sweep: np.ndarray, offset: tuple[float, float]
) -> None:
    for truth in parked_car_boxes():
        c, s = np.cos(truth[6]), np.sin(truth[6])
        click = (truth[0] + c * offset[0] - s * offset[1], truth[1] + s * offset[0] + c * offset[1])
        fitted = fit_cluster_box(sweep, click)
        assert np.hypot(*(fitted.box[:2] - truth[:2])) < CENTRE_TOLERANCE_M, (truth, fitted.box)
        assert _yaw_error_deg(fitted.box[6], truth[6]) < YAW_TOLERANCE_DEG, (truth, fitted.box)
        assert abs(fitted.box[4] - truth[4]) < 0.5  # length: the visible side spans the car
        assert abs(fitted.box[5] - truth[5]) < 0.15  # height: ground to roof
        assert abs(fitted.ground_z - GROUND_Z) < 0.05
        assert fitted.num_points > 300


def test_the_ground_is_not_part_of_the_box(sweep: np.ndarray) -> None:
    truth = parked_car_boxes()[0]
    fitted = fit_cluster_box(sweep, (truth[0], truth[1]))
    bottom = fitted.box[2] - fitted.box[5] / 2
    assert abs(bottom - GROUND_Z) < 0.05
    assert fitted.box[3] < truth[3] + 0.2 and fitted.box[4] < truth[4] + 0.2  # no road points widen it


def test_a_click_on_open_road_finds_no_cluster(sweep: np.ndarray) -> None:
    with pytest.raises(NoClusterError, match="nothing stands above the ground"):
        fit_cluster_box(sweep, (0.0, 6.0))


def test_a_click_on_the_road_beside_a_car_finds_no_cluster(sweep: np.ndarray) -> None:
    with pytest.raises(NoClusterError, match="no object within 1.5 m"):
        fit_cluster_box(sweep, (10.0, 0.0))  # the car at (10, 3) is 2 m away


def test_a_click_far_from_every_point_finds_no_cluster(sweep: np.ndarray) -> None:
    with pytest.raises(NoClusterError, match="points within"):
        fit_cluster_box(sweep, (500.0, 500.0))


def test_two_cars_parked_nose_to_tail_are_told_apart() -> None:
    cars = ((7.0, 6.0, 0.0), (12.0, 6.0, 0.0))  # 0.7 m between one's rear and the other's front
    points = parked_car_sweep(cars)
    for truth in parked_car_boxes(cars):
        fitted = fit_cluster_box(points, (truth[0], truth[1]))
        assert np.hypot(*(fitted.box[:2] - truth[:2])) < CENTRE_TOLERANCE_M, fitted.box
        assert fitted.box[4] < truth[4] + 0.2


def test_unknown_config_keys_are_errors() -> None:
    with pytest.raises(TypeError):
        ClusterBoxConfig(search_radius=3.0)  # type: ignore[call-arg]
