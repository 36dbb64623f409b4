"""M²-Track and M-Vanilla: shapes, gradients, determinism, padding, and the RTM arithmetic."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from autolabel import geometry_torch
from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import model_preset
from autolabel.model.inputs import TrackerOutput
from autolabel.model.m2track import M2Track, box_to_pose, pose_to_box, reference_box
from autolabel.model.mvanilla import MVanilla
from autolabel.model.pointnet import fold_batchnorm
from tests.autolabel.model.synthetic_pairs import synthetic_pair


def _force_output(layer: nn.Module, values: torch.Tensor) -> None:
    """Make a linear output layer return ``values`` (B-independent) whatever its input."""
    linear = layer.linear if hasattr(layer, "linear") else layer
    with torch.no_grad():
        linear.weight.zero_()
        linear.bias.copy_(values)


@pytest.mark.parametrize("preset", ["cpu", "paper"])
@pytest.mark.parametrize("kind", ["m2track", "mvanilla"])
def test_output_shapes(preset: str, kind: str) -> None:
    torch.manual_seed(0)
    model = build_model(model_preset(preset, kind=kind)).eval()
    assert isinstance(model, M2Track if kind == "m2track" else MVanilla)
    inputs, _ = synthetic_pair(batch=2, points_per_frame=64)
    with torch.no_grad():
        out = model(inputs)
    assert isinstance(out, TrackerOutput)
    assert out.box.shape == (2, 4) and out.motion_rtm.shape == (2, 4)
    assert torch.isfinite(out.box).all()
    if kind == "m2track":
        assert out.seg_logits is not None and out.seg_logits.shape == (2, 128, 2)
        assert out.box_aware is not None and out.box_aware.shape == (2, 128, 9)
        assert out.motion_logits is not None and out.motion_logits.shape == (2, 2)
        assert out.prev_pose is not None and out.prev_pose.shape == (2, 4)
        assert out.coarse_pose is not None and out.coarse_pose.shape == (2, 4)
    else:
        assert out.seg_logits is None and out.motion_logits is None and out.prev_pose is None


@pytest.mark.parametrize("kind", ["m2track", "mvanilla"])
def test_gradients_reach_every_parameter_and_the_inputs(kind: str) -> None:
    torch.manual_seed(0)
    config = model_preset("cpu", kind=kind)
    model, criterion = build_model(config).train(), build_criterion(config)
    inputs, targets = synthetic_pair(batch=4, points_per_frame=64, seed=1)
    inputs.points.requires_grad_(True)
    losses = criterion(model(inputs), targets, inputs.valid)
    losses["loss"].backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None, name
        assert parameter.grad.abs().sum() > 0, name
    # No detach in the forward: SEMIM's cycle loss back-propagates into the input geometry.
    assert inputs.points.grad is not None and inputs.points.grad.abs().sum() > 0


@pytest.mark.parametrize("kind", ["m2track", "mvanilla"])
def test_forward_is_deterministic_for_a_seed(kind: str) -> None:
    inputs, _ = synthetic_pair(batch=3, points_per_frame=64, seed=2)
    outputs = []
    for _ in range(2):
        torch.manual_seed(7)
        model = build_model(model_preset("cpu", kind=kind)).eval()
        with torch.no_grad():
            outputs.append((model(inputs).box, model(inputs).box))
    assert torch.equal(outputs[0][0], outputs[0][1])
    assert torch.equal(outputs[0][0], outputs[1][0])


def test_padding_points_do_not_change_the_prediction() -> None:
    torch.manual_seed(0)
    model = build_model(model_preset("cpu")).eval()  # eval: BN no longer mixes the points
    inputs, _ = synthetic_pair(batch=2, points_per_frame=64, seed=3, padding=10)
    garbage = inputs.points.clone()
    garbage[~inputs.valid] = 1000.0
    with torch.no_grad():
        clean = model(inputs)
        inputs.points = garbage
        noisy = model(inputs)
    torch.testing.assert_close(noisy.box, clean.box)
    torch.testing.assert_close(noisy.motion_rtm, clean.motion_rtm)


@pytest.mark.parametrize("dynamic", [True, False])
def test_m2track_boxes_follow_geometry_apply_rtm(dynamic: bool) -> None:
    torch.manual_seed(0)
    model = M2Track(model_preset("cpu")).eval()
    motion = torch.tensor([1.2, -0.4, 0.1, 0.3])
    prev_rtm = torch.tensor([0.2, 0.1, -0.05, -0.1])
    refine = torch.tensor([0.05, -0.02, 0.01, 0.04])
    logits = torch.tensor([-2.0, 2.0]) if dynamic else torch.tensor([2.0, -2.0])
    _force_output(model.motion_head.layers[-1], torch.cat([motion, logits]))
    _force_output(model.prev_head.layers[-1], prev_rtm)
    _force_output(model.refine_head, refine)
    captured: dict[str, torch.Tensor] = {}
    model.refine_encoder.register_forward_pre_hook(lambda _m, args: captured.update(points=args[0]))

    inputs, _ = synthetic_pair(batch=2, points_per_frame=32, seed=4)
    with torch.no_grad():
        out = model(inputs)

    ref = reference_box(inputs.box_size)
    prev_box = geometry_torch.apply_rtm(ref, prev_rtm.expand(2, 4))
    coarse_box = geometry_torch.apply_rtm(prev_box, (motion if dynamic else torch.zeros(4)).expand(2, 4))
    final_box = geometry_torch.apply_rtm(coarse_box, refine.expand(2, 4))
    torch.testing.assert_close(out.motion_rtm, motion.expand(2, 4))
    torch.testing.assert_close(out.prev_pose, box_to_pose(prev_box))
    torch.testing.assert_close(out.coarse_pose, box_to_pose(coarse_box))
    torch.testing.assert_close(out.box, box_to_pose(final_box))
    if not dynamic:
        torch.testing.assert_close(out.coarse_pose, out.prev_pose)
    # Stage II sees frame t-1 points carried with the target into frame t, in the coarse box's
    # frame: the same coordinates they had in the refined previous box's frame.
    canonical = captured["points"][..., :3]
    n = inputs.n_prev
    torch.testing.assert_close(canonical[:, :n], geometry_torch.world_to_box(inputs.points[:, :n], prev_box))
    torch.testing.assert_close(
        canonical[:, n:], geometry_torch.world_to_box(inputs.points[:, n:], coarse_box)
    )


def test_mvanilla_box_is_the_reference_box_moved_by_its_rtm() -> None:
    torch.manual_seed(0)
    model = MVanilla(model_preset("cpu", kind="mvanilla")).eval()
    rtm = torch.tensor([0.8, 0.3, -0.1, math.pi - 0.05])
    _force_output(model.motion_head.layers[-1], rtm)
    inputs, _ = synthetic_pair(batch=2, points_per_frame=32, seed=5)
    with torch.no_grad():
        out = model(inputs)
    expected = geometry_torch.apply_rtm(reference_box(inputs.box_size), rtm.expand(2, 4))
    torch.testing.assert_close(out.box, box_to_pose(expected))
    torch.testing.assert_close(pose_to_box(out.box, inputs.box_size)[:, 3:6], inputs.box_size)


def test_folded_model_matches_the_eval_model() -> None:
    torch.manual_seed(0)
    model = build_model(model_preset("cpu"))
    inputs, targets = synthetic_pair(batch=4, points_per_frame=64, seed=6)
    model.train()
    with torch.no_grad():
        model(inputs)  # one training forward so the BN running statistics are not the identity
    model.eval()
    folded = fold_batchnorm(model)
    with torch.no_grad():
        expected, actual = model(inputs), folded(inputs)
    torch.testing.assert_close(actual.box, expected.box, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(actual.seg_logits, expected.seg_logits, atol=1e-4, rtol=1e-4)


def test_a_few_steps_reduce_the_loss() -> None:
    torch.manual_seed(0)
    config = model_preset("cpu")
    model, criterion = build_model(config).train(), build_criterion(config)
    inputs, targets = synthetic_pair(batch=8, points_per_frame=64, seed=7)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    # 20 steps: since the regressions no longer tune the segmentation's box-aware outputs
    # (see test_box_regressions_do_not_train_the_segmentation), halving them on one batch takes
    # 20 steps (0.29 of 0.69) instead of 12 (0.53 at 12).
    for _ in range(20):
        losses = criterion(model(inputs), targets, inputs.valid)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        history.append({name: value.item() for name, value in losses.items()})
    regression = [sum(h[name] for name in ("motion", "prev", "coarse", "box")) for h in history]
    assert regression[-1] < 0.5 * regression[0]
    assert history[-1]["loss"] < history[0]["loss"]
    assert history[-1]["motion_cls"] < history[0]["motion_cls"]


def test_box_regressions_do_not_train_the_segmentation() -> None:
    """The defect behind the cpu preset's flat segmentation loss: the four box regressions
    reached the segmentation network through the predicted box-aware distances that stages I
    and II read, and outweighed its own cross-entropy (0.61 after 16k samples, the constant
    predictor's 0.64). Only L_seg and L_box_aware may train it; the points keep their gradient."""
    torch.manual_seed(0)
    config = model_preset("cpu")
    model, criterion = build_model(config).train(), build_criterion(config)
    inputs, targets = synthetic_pair(batch=4, points_per_frame=64, seed=3)
    inputs.points.requires_grad_(True)
    terms = criterion(model(inputs), targets, inputs.valid)
    sum(terms[name] for name in ("motion", "prev", "coarse", "box")).backward()
    for name, parameter in model.segmentation.named_parameters():
        assert parameter.grad is None or parameter.grad.abs().sum() == 0, name
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.parameters())
    assert inputs.points.grad is not None and inputs.points.grad.abs().sum() > 0
