"""PointNet building blocks shared by M²-Track and M-Vanilla: per-point MLPs and masked max-pools.

Layout is channels-last, (B, P, C), with ``nn.Linear`` on the flattened (B*P, C) points and
``BatchNorm1d`` over those B*P rows (the same statistics as a Conv1d(kernel 1) + BN on (B, C, P)).
Measured on the 2-core CPU in fp32 for the paper's 64-64-64-128-1024 MLP + max-pool (forward,
and forward + backward, batches 1x2048, 8x2048, 32x512 points): with 2 torch threads Linear on
(B*P, C) took 10-30 % less wall time than Conv1d on (B, C, P); on 1 thread both cost the same
CPU time within 10 %. Channels-last is also the layout of ModelInputs and of the geometry
functions ((B, P, 3) points), so the network needs no transposes.

BatchNorm statistics include padding points (``valid`` False): they are computed over every
slot, identically in training and evaluation, so the running statistics match what the network
saw; only pooling and the losses look at ``valid``.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class LinearBN(nn.Module):
    """Linear layer, then BatchNorm1d and ReLU (both optional), on (N, C_in) rows."""

    def __init__(self, in_channels: int, out_channels: int, norm: bool = True, relu: bool = True) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels)
        self.norm: nn.Module = nn.BatchNorm1d(out_channels) if norm else nn.Identity()
        self.relu = relu

    def forward(self, x: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """x: (N, C_in). keep: optional (N, 1) bool; rows where it is False come out as 0."""
        x = self.norm(self.linear(x))
        # The linear/BN output is a fresh tensor that no backward reads, so editing it in place
        # is safe and saves a (N, C) copy per op (ReLU's backward reads the result, left as is).
        if keep is not None:
            x = x.masked_fill_(~keep, 0.0)
        return torch.relu_(x) if self.relu else x

    def fold_batchnorm_(self) -> None:
        """Fold an eval-mode BatchNorm into the linear layer's weights (inference only)."""
        if isinstance(self.norm, nn.BatchNorm1d):
            self.linear = torch.nn.utils.fusion.fuse_linear_bn_eval(self.linear, self.norm)
            self.norm = nn.Identity()


class SharedMLP(nn.Module):
    """A stack of LinearBN layers applied to the last dimension of (..., C_in) inputs.

    Every layer has BatchNorm + ReLU, except the last one when ``plain_last`` (an output layer).
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...], plain_last: bool = False) -> None:
        super().__init__()
        layers = []
        for index, width in enumerate(widths):
            hidden = not (plain_last and index == len(widths) - 1)
            layers.append(LinearBN(in_channels, width, norm=hidden, relu=hidden))
            in_channels = width
        self.layers = nn.ModuleList(layers)
        self.out_channels = in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        for layer in self.layers:
            x = layer(x)
        return x.reshape(*lead, x.shape[-1])

    def max_pool(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, P, C_in) points, (B, P) bool mask (>= 1 True per sample) -> (B, C_out) max over the mask.

        The last layer ends in a ReLU, so every feature is >= 0: zeroing the masked-out points
        (in place, before that ReLU) and taking a plain max gives the max over the masked points,
        without the (B, P, C_out) copy that filling them with -inf would cost (about 10 % of the
        paper network's forward). No gradient reaches masked-out points through the max (in
        training they still take part in the BatchNorm batch statistics).
        """
        if not self.layers[-1].relu:
            raise ValueError("max_pool needs a ReLU on the last layer (a SharedMLP without plain_last)")
        batch, points, _ = x.shape
        x = x.reshape(batch * points, -1)
        for layer in self.layers[:-1]:
            x = layer(x)
        x = self.layers[-1](x, keep=mask.reshape(batch * points, 1))
        return x.reshape(batch, points, -1).amax(dim=1)


def pooling_mask(selected: torch.Tensor | None, valid: torch.Tensor) -> torch.Tensor:
    """(B, P) bool mask of the points to max-pool over.

    ``selected & valid``; a sample with no such point falls back to its valid points, and a
    sample with no valid point at all (an empty search region) to every slot, so the pooled
    feature is always finite.
    """
    mask = valid if selected is None else selected & valid
    mask = torch.where(mask.any(dim=1, keepdim=True), mask, valid)
    return torch.where(mask.any(dim=1, keepdim=True), mask, torch.ones_like(mask))


class PointNetEncoder(nn.Module):
    """Per-point MLP, masked max-pool over the points, MLP on the pooled vector: (B, P, C) -> (B, D)."""

    def __init__(
        self, in_channels: int, point_widths: tuple[int, ...], global_widths: tuple[int, ...]
    ) -> None:
        super().__init__()
        self.point_mlp = SharedMLP(in_channels, point_widths)
        self.global_mlp = SharedMLP(point_widths[-1], global_widths)
        self.out_channels = self.global_mlp.out_channels

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """points: (B, P, C) features; mask: (B, P) bool (see pooling_mask). Returns (B, D)."""
        return self.global_mlp(self.point_mlp.max_pool(points, mask))


class LocalGlobalLinear(nn.Module):
    """Linear(concat(local, global)) + BN + ReLU, with the global half computed once per sample.

    Equals ``Linear(C_local + C_global, C_out)`` on ``concat(local, global broadcast to every
    point)`` with weight ``[W_local | W_global]``: the global feature is the same for each of a
    sample's P points, so ``W_global @ global`` is computed once per sample and broadcast
    instead of once per point (for the paper's network, 1024 of the 1088 input channels; about
    40 % of the whole model's FLOPs).
    """

    def __init__(self, local_channels: int, global_channels: int, out_channels: int) -> None:
        super().__init__()
        self.local_linear = nn.Linear(local_channels, out_channels)
        self.global_linear = nn.Linear(global_channels, out_channels, bias=False)
        self.norm: nn.Module = nn.BatchNorm1d(out_channels)

    def forward(self, local: torch.Tensor, global_feature: torch.Tensor) -> torch.Tensor:
        """local: (B, P, C_local); global_feature: (B, C_global). Returns (B, P, C_out)."""
        batch, points, _ = local.shape
        # In place: the linear output is fresh and its backward does not read it.
        mixed = self.local_linear(local).add_(self.global_linear(global_feature).unsqueeze(1))
        mixed = self.norm(mixed.reshape(batch * points, -1))
        return torch.relu_(mixed).reshape(batch, points, -1)

    def fold_batchnorm_(self) -> None:
        """Fold an eval-mode BatchNorm into both halves of the weight (inference only)."""
        if not isinstance(self.norm, nn.BatchNorm1d):
            return
        norm = self.norm
        scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
        with torch.no_grad():
            self.local_linear.weight.mul_(scale[:, None])
            self.global_linear.weight.mul_(scale[:, None])
            self.local_linear.bias.copy_((self.local_linear.bias - norm.running_mean) * scale + norm.bias)
        self.norm = nn.Identity()


class SegmentationPointNet(nn.Module):
    """PointNet segmentation network: (B, P, C_in) points -> (B, P, C_out) per-point outputs.

    First MLP per point; max-pool of its last layer over the valid points gives the global
    feature, which joins the output of layer ``skip_layer`` (1-based) in a second per-point MLP
    ending in a plain linear layer (BatchNorm + ReLU everywhere else).
    """

    def __init__(
        self,
        in_channels: int,
        point_widths: tuple[int, ...],
        skip_layer: int,
        head_widths: tuple[int, ...],
        out_channels: int,
    ) -> None:
        super().__init__()
        self.local_mlp = SharedMLP(in_channels, point_widths[:skip_layer])
        self.global_point_mlp = SharedMLP(point_widths[skip_layer - 1], point_widths[skip_layer:])
        self.fuse = LocalGlobalLinear(point_widths[skip_layer - 1], point_widths[-1], head_widths[0])
        self.head = SharedMLP(head_widths[0], (*head_widths[1:], out_channels), plain_last=True)

    def forward(self, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """points: (B, P, C_in); valid: (B, P) bool, padding excluded from the max-pool."""
        local = self.local_mlp(points)
        global_feature = self.global_point_mlp.max_pool(local, pooling_mask(None, valid))
        return self.head(self.fuse(local, global_feature))


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode with every BatchNorm folded into the layer before it.

    Outputs equal the eval-mode model's (up to float rounding) at less cost; the copy is for
    inference only (it has no BatchNorm left to train).
    """
    folded = copy.deepcopy(model).eval()
    for module in folded.modules():
        if isinstance(module, LinearBN | LocalGlobalLinear):
            module.fold_batchnorm_()
    return folded
