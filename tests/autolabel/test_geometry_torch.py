"""Torch box geometry: agrees with numpy, broadcasts over batches, is differentiable, device-agnostic."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import autolabel.geometry as geometry_np
import autolabel.geometry_torch as geometry

RNG_SEED = 7


def random_inputs(batch: tuple[int, ...], n_points: int = 10) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(RNG_SEED)
    centres = rng.normal(scale=5.0, size=(*batch, 3))
    sizes = rng.uniform(0.5, 4.0, size=(*batch, 3))
    yaws = rng.uniform(-4.0, 4.0, size=(*batch, 1))
    box = np.concatenate([centres, sizes, yaws], axis=-1)
    other = np.concatenate([centres + rng.normal(size=centres.shape), sizes, yaws + 1.0], axis=-1)
    return {
        "box": torch.tensor(box),
        "other": torch.tensor(other),
        "points": torch.tensor(centres[..., None, :] + rng.normal(scale=2.0, size=(*batch, n_points, 3))),
        "rtm": torch.tensor(rng.normal(size=(*batch, 4))),
        "rtm2": torch.tensor(rng.normal(size=(*batch, 4))),
    }


CASES: dict[str, tuple[str, ...]] = {
    "box_corners": ("box",),
    "world_to_box": ("points", "box"),
    "box_to_world": ("points", "box"),
    "points_in_box": ("points", "box"),
    "points_in_boxes": ("points", "box"),
    "rtm_between": ("box", "other"),
    "apply_rtm": ("box", "rtm"),
    "invert_rtm": ("rtm",),
    "compose_rtm": ("rtm", "rtm2"),
    "apply_rtm_to_points": ("points", "box", "rtm"),
    "box_aware_features": ("points", "box"),
    "center_distance": ("box", "other"),
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("batch", [(4,), (2, 3)])
def test_matches_numpy(name: str, batch: tuple[int, ...]) -> None:
    inputs = random_inputs(batch)
    args = [inputs[key] for key in CASES[name]]
    actual = getattr(geometry, name)(*args).numpy()
    expected = getattr(geometry_np, name)(*[a.numpy() for a in args])
    assert actual.shape == expected.shape
    np.testing.assert_allclose(actual, expected, atol=1e-10)


def test_points_in_boxes_batched_shapes() -> None:
    inputs = random_inputs((4,), n_points=50)
    mask = geometry.points_in_boxes(inputs["points"], inputs["box"], scale=1.25, margin=0.1)
    assert mask.shape == (4, 50) and mask.dtype == torch.bool
    for b in range(4):
        expected = geometry_np.points_in_box(
            inputs["points"][b].numpy(), inputs["box"][b].numpy(), scale=1.25, margin=0.1
        )
        np.testing.assert_array_equal(mask[b].numpy(), expected)
    # One cloud against N boxes, as in numpy: (P, 3) with (N, 7) -> (N, P).
    assert geometry.points_in_boxes(inputs["points"][0], inputs["box"]).shape == (4, 50)


def test_wrap_angle_range_and_gradient() -> None:
    angles = torch.tensor([0.0, math.pi, -math.pi, 7.0, -7.0, 100.0], dtype=torch.float64, requires_grad=True)
    wrapped = geometry.wrap_angle(angles)
    assert bool(((wrapped >= -math.pi) & (wrapped < math.pi)).all())
    np.testing.assert_allclose(torch.cos(wrapped).detach(), torch.cos(angles).detach(), atol=1e-12)
    wrapped.sum().backward()
    np.testing.assert_allclose(angles.grad.numpy(), np.ones(6))


DIFFERENTIABLE: dict[str, Callable[..., torch.Tensor]] = {
    "box_corners": lambda box, points, rtm: geometry.box_corners(box),
    "world_to_box": lambda box, points, rtm: geometry.world_to_box(points, box),
    "box_to_world": lambda box, points, rtm: geometry.box_to_world(points, box),
    "rtm_between": lambda box, points, rtm: geometry.rtm_between(box, geometry.apply_rtm(box, rtm)),
    "apply_rtm": lambda box, points, rtm: geometry.apply_rtm(box, rtm),
    "invert_compose": lambda box, points, rtm: geometry.compose_rtm(rtm, geometry.invert_rtm(rtm * 0.5)),
    "apply_rtm_to_points": lambda box, points, rtm: geometry.apply_rtm_to_points(points, box, rtm),
    "box_aware_features": lambda box, points, rtm: geometry.box_aware_features(points, box),
}


@pytest.mark.parametrize("name", sorted(DIFFERENTIABLE))
def test_gradcheck(name: str) -> None:
    inputs = random_inputs((2,), n_points=3)
    # Keep yaws and rotations away from the +-pi wrap, where the wrapped angle jumps.
    box = inputs["box"].clone()
    box[:, 6] = torch.tensor([0.4, -1.1])
    rtm = inputs["rtm"].clone()
    rtm[:, 3] = torch.tensor([0.3, -0.2])
    args = tuple(t.requires_grad_(True) for t in (box, inputs["points"].clone(), rtm))
    assert torch.autograd.gradcheck(DIFFERENTIABLE[name], args)


def test_cycle_loss_backpropagates_to_every_input() -> None:
    """Forward motion, then backward motion: the SEMIM-style cycle residual has gradients."""
    inputs = random_inputs((3,))
    box = inputs["box"].float().requires_grad_(True)
    forward = inputs["rtm"].float().requires_grad_(True)
    backward = (-inputs["rtm2"] * 0.1).float().requires_grad_(True)
    back_again = geometry.apply_rtm(geometry.apply_rtm(box, forward), backward)
    residual = geometry.rtm_between(box, back_again)
    loss = residual[..., :3].square().sum() + torch.sin(residual[..., 3]).square().sum()
    loss.backward()
    for tensor in (box, forward, backward):
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all() and tensor.grad.abs().sum() > 0


def test_box_aware_features_gradient_finite_on_a_corner() -> None:
    box = torch.tensor([0.0, 0.0, 0.0, 2.0, 4.0, 2.0, 0.0], requires_grad=True)
    points = geometry.box_corners(box.detach())[:1].clone().requires_grad_(True)
    geometry.box_aware_features(points, box).sum().backward()
    assert torch.isfinite(points.grad).all() and torch.isfinite(box.grad).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_keeps_dtype_and_device(dtype: torch.dtype) -> None:
    # The meta device checks that no function builds a constant on the CPU behind the caller's back.
    for device in ("cpu", "meta"):
        inputs = {k: v.to(device=device, dtype=dtype) for k, v in random_inputs((2,)).items()}
        for name, keys in CASES.items():
            out = getattr(geometry, name)(*[inputs[k] for k in keys])
            assert out.device.type == device, name
            assert out.dtype == (torch.bool if name.startswith("points_in") else dtype), name


finite = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(finite, min_size=3, max_size=3),
    st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4),
    st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4),
    st.floats(-10.0, 10.0),
)
def test_rtm_round_trips(centre: list[float], r1: list[float], r2: list[float], yaw: float) -> None:
    box = torch.tensor([*centre, 1.5, 4.0, 1.6, yaw], dtype=torch.float64)
    first, second = torch.tensor(r1, dtype=torch.float64), torch.tensor(r2, dtype=torch.float64)
    back = geometry.apply_rtm(geometry.apply_rtm(box, first), geometry.invert_rtm(first))
    torch.testing.assert_close(back[:6], box[:6], atol=1e-9, rtol=0)
    assert abs(float(geometry.wrap_angle(back[6] - box[6]))) < 1e-9
    composed = geometry.apply_rtm(box, geometry.compose_rtm(first, second))
    stepwise = geometry.apply_rtm(geometry.apply_rtm(box, first), second)
    torch.testing.assert_close(composed[:6], stepwise[:6], atol=1e-9, rtol=0)
    assert abs(float(geometry.wrap_angle(composed[6] - stepwise[6]))) < 1e-9
