"""PointNet blocks: the per-sample global half of the segmentation layer, masked pooling, BN folding."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from autolabel.model.pointnet import (
    LocalGlobalLinear,
    SegmentationPointNet,
    SharedMLP,
    fold_batchnorm,
    pooling_mask,
)


def _concat_reference(
    layer: LocalGlobalLinear, local: torch.Tensor, global_feature: torch.Tensor
) -> torch.Tensor:
    """The plain PointNet formulation: copy the global feature to every point, concatenate, Linear."""
    linear = nn.Linear(local.shape[-1] + global_feature.shape[-1], layer.local_linear.out_features)
    with torch.no_grad():
        linear.weight.copy_(torch.cat([layer.local_linear.weight, layer.global_linear.weight], dim=1))
        linear.bias.copy_(layer.local_linear.bias)
    batch, points, _ = local.shape
    joined = torch.cat([local, global_feature.unsqueeze(1).expand(-1, points, -1)], dim=-1)
    return torch.relu(layer.norm(linear(joined).reshape(batch * points, -1))).reshape(batch, points, -1)


def _perturb_batchnorm(module: nn.Module, generator: torch.Generator) -> None:
    """Give every BatchNorm non-trivial running statistics and affine parameters."""
    for norm in module.modules():
        if isinstance(norm, nn.BatchNorm1d):
            channels = norm.num_features
            norm.running_mean.copy_(torch.randn(channels, generator=generator) * 0.3)
            norm.running_var.copy_(torch.rand(channels, generator=generator) + 0.5)
            with torch.no_grad():
                norm.weight.copy_(torch.rand(channels, generator=generator) + 0.5)
                norm.bias.copy_(torch.randn(channels, generator=generator) * 0.2)


@pytest.mark.parametrize("training", [True, False])
def test_local_global_linear_equals_plain_concatenation(training: bool) -> None:
    torch.manual_seed(0)
    layer = LocalGlobalLinear(64, 1024, 512).train(training)
    _perturb_batchnorm(layer, torch.Generator().manual_seed(1))
    local, global_feature = torch.randn(3, 200, 64), torch.randn(3, 1024)
    # The reference runs second in training mode: BN statistics come from the batch either way.
    fused = layer(local, global_feature)
    reference = _concat_reference(layer, local, global_feature)
    assert fused.shape == (3, 200, 512)
    torch.testing.assert_close(fused, reference, atol=1e-5, rtol=1e-5)


def test_segmentation_network_equals_the_concatenating_pointnet() -> None:
    """The paper-size segmentation PointNet against a plain forward with the same weights."""
    torch.manual_seed(0)
    net = SegmentationPointNet(14, (64, 64, 64, 128, 1024), 2, (512, 256, 128, 128), 11).eval()
    _perturb_batchnorm(net, torch.Generator().manual_seed(2))
    points = torch.randn(2, 300, 14)
    valid = torch.ones(2, 300, dtype=torch.bool)
    with torch.no_grad():
        local = net.local_mlp(points)
        global_feature = net.global_point_mlp(local).amax(dim=1)  # plain max over all points
        reference = net.head(_concat_reference(net.fuse, local, global_feature))
        fused = net(points, valid)
    assert fused.shape == (2, 300, 11)
    torch.testing.assert_close(fused, reference, atol=1e-5, rtol=1e-5)


def test_shared_mlp_layers() -> None:
    mlp = SharedMLP(5, (8, 3), plain_last=True)
    assert isinstance(mlp.layers[0].norm, nn.BatchNorm1d) and mlp.layers[0].relu
    assert isinstance(mlp.layers[1].norm, nn.Identity) and not mlp.layers[1].relu
    assert mlp(torch.randn(2, 7, 5)).shape == (2, 7, 3)
    assert mlp.out_channels == 3


@pytest.mark.parametrize("training", [True, False])
def test_max_pool_is_the_max_over_the_masked_points(training: bool) -> None:
    torch.manual_seed(0)
    mlp = SharedMLP(6, (16, 32)).train(training)
    points = torch.randn(3, 40, 6, requires_grad=True)
    mask = torch.rand(3, 40) < 0.3
    mask[:, 0] = True
    pooled = mlp.max_pool(points, mask)
    # Reference: the plain features with the masked-out points at -inf.
    features = mlp(points)
    reference = features.masked_fill(~mask.unsqueeze(-1), float("-inf")).amax(dim=1)
    if training:  # the reference forward updated the BN running stats, not the batch statistics
        torch.testing.assert_close(pooled, reference)
    else:
        assert torch.equal(pooled, reference)
    (grad,) = torch.autograd.grad(pooled.sum(), points)
    (reference_grad,) = torch.autograd.grad(reference.sum(), points)
    torch.testing.assert_close(grad, reference_grad)
    if not training:  # (in training, BN's batch statistics tie every point to the others)
        assert grad[~mask].abs().sum() == 0  # masked-out points get no gradient


def test_max_pool_needs_a_final_relu() -> None:
    with pytest.raises(ValueError, match="ReLU"):
        SharedMLP(3, (4,), plain_last=True).max_pool(torch.randn(1, 5, 3), torch.ones(1, 5, dtype=torch.bool))


def test_pooling_mask_fallbacks() -> None:
    selected = torch.tensor([[True, False, False], [False, False, False], [True, True, False]])
    valid = torch.tensor([[True, True, False], [True, False, True], [False, False, False]])
    mask = pooling_mask(selected, valid)
    assert mask.tolist() == [
        [True, False, False],  # selected and valid
        [True, False, True],  # nothing selected: every valid point
        [True, True, True],  # no valid point at all: every slot, so the max stays finite
    ]
    assert pooling_mask(None, valid)[0].tolist() == [True, True, False]


def test_fold_batchnorm_keeps_the_eval_outputs() -> None:
    torch.manual_seed(0)
    net = SegmentationPointNet(14, (16, 16, 32), 1, (32, 16), 11).eval()
    _perturb_batchnorm(net, torch.Generator().manual_seed(3))
    folded = fold_batchnorm(net)
    assert not any(isinstance(m, nn.BatchNorm1d) for m in folded.modules())
    assert any(isinstance(m, nn.BatchNorm1d) for m in net.modules())  # the original is untouched
    points, valid = torch.randn(2, 50, 14), torch.ones(2, 50, dtype=torch.bool)
    with torch.no_grad():
        torch.testing.assert_close(folded(points, valid), net(points, valid), atol=1e-5, rtol=1e-5)
