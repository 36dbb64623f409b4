"""Batched preprocessing from raw sweeps and reference boxes to ``ModelInputs``.

Shared by training (the pair collator) and by the tracker: both crop each sweep to the
reference box enlarged by a margin, move the points into the reference box's canonical
frame (centre at the origin, heading +x, z up, metres) and sample a fixed number per frame.

Sampling is a pure function of (seed, point index within its own sweep), not of the batch:
every in-region point gets a hashed random key and the ``n`` smallest keys are kept (random
without replacement); when fewer than ``n`` points are in the region, every one is kept and
the remaining slots are hashed draws with replacement. So a sample gives the same points
whether it is processed alone or in a batch, and a tracker that passes no generator is
deterministic (``SearchRegionConfig.seed``). Training passes a ``torch.Generator``, which
draws one seed per sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch.nn.utils.rnn import pad_sequence

from autolabel.errors import ConfigError
from autolabel.geometry_torch import box_aware_features, points_in_box, world_to_box
from autolabel.model.inputs import TIME_CURRENT, TIME_PREVIOUS, ModelInputs

_MASK32 = 0xFFFFFFFF
_HASH_MULTIPLIER = 0x45D9F3B  # odd, < 2**27: products of 32-bit values stay inside int64
_FILL_SALT = 0x9E3779B9  # separates the with-replacement draws from the ordering keys
# Up to this many points per cloud, the exact box test runs on every point (cropped clouds);
# above it a cheap strip test filters first (whole sweeps). Measured on this project's CPU
# box: direct ~3x faster on 32 KITTI crops of ~4k points, strip ~4x faster on 120k sweeps.
_DIRECT_TEST_MAX_POINTS = 32768


@dataclass(frozen=True)
class SearchRegionConfig:
    """How the search region is cut and sampled (M²-Track Sec. 3.8 "Network input").

    margin: metres added on every side of the reference box (the paper enlarges it by 2 m).
    n_prev / n_cur: points sampled from frame t-1 / frame t (1024 each in the paper).
    prior_box_scale: scale of the reference box that sets prior targetness 1 (1.0: the box itself).
    sampling: "random" (hashed keys, see the module docstring) or "first" (the first in-region
        points in sweep order, cycling when too few; deterministic but spatially biased for
        sweeps stored ring by ring, so meant for debugging).
    seed: the sampling seed used when no generator is given (inference).
    """

    margin: float = 2.0
    n_prev: int = 1024
    n_cur: int = 1024
    prior_box_scale: float = 1.0
    sampling: Literal["random", "first"] = "random"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sampling not in ("random", "first"):
            raise ConfigError(
                f"SearchRegionConfig.sampling must be 'random' or 'first', got {self.sampling!r}"
            )
        if self.n_prev < 1 or self.n_cur < 1 or self.margin < 0:
            raise ConfigError(f"SearchRegionConfig needs n_prev, n_cur >= 1 and margin >= 0, got {self}")


def build_model_inputs(
    prev_points: Sequence[torch.Tensor],
    cur_points: Sequence[torch.Tensor],
    ref_boxes: torch.Tensor,
    config: SearchRegionConfig | None = None,
    generator: torch.Generator | None = None,
) -> ModelInputs:
    """B frame pairs -> ModelInputs in each reference box's canonical frame.

    prev_points / cur_points: B tensors (N_i, C >= 3) of frame t-1 / t points, x, y, z first, in
        the frame the reference boxes are given in (LiDAR frame, metres). Passing the same tensor
        object for every sample (one sweep, several tracks) avoids copying it B times.
    ref_boxes: (B, 7) reference boxes (x, y, z, w, l, h, yaw).
    generator: when given, one sampling seed per sample is drawn from it; else config.seed.
    """
    config = config or SearchRegionConfig()
    if ref_boxes.dim() != 2 or ref_boxes.shape[1] != 7:
        raise ValueError(f"ref_boxes must be (B, 7), got {tuple(ref_boxes.shape)}")
    batch = ref_boxes.shape[0]
    if len(prev_points) != batch or len(cur_points) != batch:
        raise ValueError(
            f"got {len(prev_points)} previous and {len(cur_points)} current clouds for {batch} boxes"
        )
    device = ref_boxes.device
    ref = ref_boxes.detach().to(torch.float64)
    seeds = _sample_seeds(batch, config, generator).to(device)

    prev_xyz, prev_valid = _sample_search_region(prev_points, ref, config.n_prev, config, seeds, stream=0)
    cur_xyz, cur_valid = _sample_search_region(cur_points, ref, config.n_cur, config, seeds, stream=1)

    # The reference box in its own canonical frame: (0, 0, 0, w, l, h, 0).
    canonical_ref = torch.zeros(batch, 7, dtype=torch.float32, device=device)
    canonical_ref[:, 3:6] = ref[:, 3:6].to(torch.float32)
    prior_prev = points_in_box(prev_xyz, canonical_ref, scale=config.prior_box_scale) & prev_valid
    box_aware_prev = box_aware_features(prev_xyz, canonical_ref) * prev_valid.unsqueeze(-1)

    f32 = {"dtype": torch.float32, "device": device}
    return ModelInputs(
        points=torch.cat([prev_xyz, cur_xyz], dim=1),
        time=torch.cat(
            [
                torch.full((batch, config.n_prev), TIME_PREVIOUS, **f32),
                torch.full((batch, config.n_cur), TIME_CURRENT, **f32),
            ],
            dim=1,
        ),
        # Frame t points get 0.5 (unknown) only where they are real points; padding gets 0.
        prior=torch.cat([prior_prev.to(torch.float32), 0.5 * cur_valid.to(torch.float32)], dim=1),
        box_aware=torch.cat([box_aware_prev, torch.zeros(batch, config.n_cur, 9, **f32)], dim=1),
        box_size=ref[:, 3:6].to(torch.float32),
        valid=torch.cat([prev_valid, cur_valid], dim=1),
        n_prev=config.n_prev,
    )


def _sample_seeds(batch: int, config: SearchRegionConfig, generator: torch.Generator | None) -> torch.Tensor:
    """(B,) int64 sampling seeds: drawn from the generator, else config.seed for every sample."""
    if generator is None:
        return torch.full((batch,), config.seed, dtype=torch.int64)
    return torch.randint(0, 2**31 - 1, (batch,), generator=generator, dtype=torch.int64)


def _pad_clouds(clouds: Sequence[torch.Tensor], device: torch.device) -> torch.Tensor:
    """B clouds (N_i, C) -> (B, Nmax, C') float32, padded with NaN (C' = C, or 3 if widths differ).

    NaN padding fails every comparison, so padded slots never enter a search region and no
    length mask is needed. When every sample shares one cloud it is expanded, not copied.
    """
    first = clouds[0]
    if all(cloud is first for cloud in clouds):
        return first.to(device=device, dtype=torch.float32).unsqueeze(0).expand(len(clouds), -1, -1)
    if len({cloud.shape[1] for cloud in clouds}) > 1:
        clouds = [cloud[:, :3] for cloud in clouds]
    # Whole rows: copying contiguous rows is several times faster than copying xyz column slices.
    rows = [cloud.to(device=device, dtype=torch.float32) for cloud in clouds]
    return pad_sequence(rows, batch_first=True, padding_value=float("nan"))


def _region_candidates(
    padded: torch.Tensor, ref: torch.Tensor, margin: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (sample, index) int64 of the points inside each enlarged reference box, row-major order.

    Clouds already cropped near the box (training) take the exact rotated-box test directly.
    For whole sweeps only a strip test on x touches all B * Nmax points (half width = the
    enlarged box's circumradius, so a superset); the y strip and the exact test then run on
    the survivors, several times cheaper than transforming the whole sweep. Both paths run
    the same exact test on the same float32 values, so they select the same points.
    """
    ref32 = ref.to(torch.float32)
    if padded.shape[1] <= _DIRECT_TEST_MAX_POINTS:
        return points_in_box(padded[..., :3], ref32, margin=margin).nonzero(as_tuple=True)
    reach = torch.linalg.vector_norm(ref[:, 3:5] / 2 + margin, dim=-1) + 1e-3  # (B,) metres
    low = (ref[:, :2] - reach[:, None]).to(torch.float32)  # (B, 2)
    high = (ref[:, :2] + reach[:, None]).to(torch.float32)
    x = padded[..., 0]
    near = x >= low[:, 0:1]
    near &= x <= high[:, 0:1]
    sample, index = near.nonzero(as_tuple=True)
    y = padded[sample, index, 1]
    keep = (y >= low[sample, 1]) & (y <= high[sample, 1])
    sample, index = sample[keep], index[keep]
    xyz = padded[sample, index, :3].unsqueeze(1)  # (K, 1, 3)
    inside = points_in_box(xyz, ref32[sample], margin=margin).squeeze(1)
    return sample[inside], index[inside]


def _hash32(values: torch.Tensor) -> torch.Tensor:
    """int64 values -> pseudo-random int64 in [0, 2**32); a bijection on the low 32 bits."""
    x = values & _MASK32
    x = (((x >> 16) ^ x) * _HASH_MULTIPLIER) & _MASK32
    x = (((x >> 16) ^ x) * _HASH_MULTIPLIER) & _MASK32
    return (x >> 16) ^ x


def _sample_search_region(
    clouds: Sequence[torch.Tensor],
    ref: torch.Tensor,
    n: int,
    config: SearchRegionConfig,
    seeds: torch.Tensor,
    stream: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (B, n, 3) float32 canonical coordinates of the sampled points, (B, n) bool valid.

    ref: (B, 7) float64 reference boxes; stream separates the t-1 and t draws of one seed.
    """
    batch, device = ref.shape[0], ref.device
    if batch == 0:
        return torch.zeros(0, n, 3, device=device), torch.zeros(0, n, dtype=torch.bool, device=device)
    padded = _pad_clouds(clouds, device)
    sample_of, index_of = _region_candidates(padded, ref, config.margin)  # grouped by sample
    counts = torch.bincount(sample_of, minlength=batch)  # (B,)
    valid = (counts > 0)[:, None].expand(batch, n)
    if sample_of.numel() == 0:
        return torch.zeros(batch, n, 3, dtype=torch.float32, device=device), valid.clone()

    base = _hash32(seeds * 2 + stream)  # (B,) per-sample, per-frame stream
    key = _hash32(base[sample_of] + index_of) if config.sampling == "random" else index_of
    # Sort by sample first (keys are < 2**32), then by key within the sample.
    order = torch.argsort(sample_of * (1 << 32) + key)  # (K,) positions into the in-region list

    slots = torch.arange(n, device=device)
    safe_counts = counts.clamp_min(1)[:, None]
    if config.sampling == "random":
        fill = _hash32(_hash32(base ^ _FILL_SALT)[:, None] + slots) % safe_counts
    else:
        fill = slots % safe_counts
    # The first min(n, count) slots take the lowest keys (no repeats); the rest draw with repeats.
    rank = torch.where(slots < counts[:, None], slots, fill)  # (B, n)
    offsets = torch.cumsum(counts, 0) - counts
    chosen = order[(offsets[:, None] + rank).clamp_max(order.numel() - 1)]  # (B, n)
    world = padded[sample_of[chosen], index_of[chosen], :3]  # (B, n, 3)
    # float64 for the transform: world coordinates are tens of metres, the network sees centimetres.
    canonical = world_to_box(world.to(torch.float64), ref).to(torch.float32)
    return torch.where(valid[..., None], canonical, 0.0), valid.clone()
