"""PairDataset and collate_pairs: raw samples, cropping, batching, seeding, workers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel import geometry
from autolabel.search_region import SearchRegionConfig
from autolabel.train.augment import AugmentConfig
from autolabel.train.dataset import PairCollator, PairDataset, collate_pairs, crop_to_reach
from autolabel.train.pairs import build_pair_specs
from tests.autolabel.train.synthetic import synthetic_sequence

SEARCH = SearchRegionConfig(n_prev=128, n_cur=128)


def _dataset(augment: AugmentConfig | None = None, seed: int = 0) -> PairDataset:
    sequences = [synthetic_sequence(n_frames=5, name="a"), synthetic_sequence(n_frames=4, name="b")]
    return PairDataset(sequences, build_pair_specs(sequences), augment, SEARCH, seed=seed)


def test_unaugmented_sample_is_the_ground_truth_pair() -> None:
    dataset = _dataset()
    sample = dataset[0]
    spec = dataset.specs[0]
    track = dataset.sequences[0].tracks[spec.track_index]
    np.testing.assert_array_equal(sample.gt_prev, track.box_at(spec.prev_frame))
    np.testing.assert_array_equal(sample.gt_cur, track.box_at(spec.cur_frame))
    np.testing.assert_array_equal(sample.ref_box, sample.gt_prev)
    assert sample.pair_id == "a/1/0-1" and sample.weight == 1.0
    assert sample.prev_points.dtype == np.float32 and sample.prev_points.shape[1] == 3
    full = dataset.sequences[0].sequence.frames[spec.prev_frame].xyz
    assert len(sample.prev_points) < len(full) // 4  # the crop keeps workers' messages small


def test_crop_keeps_every_search_region_point() -> None:
    sweep = synthetic_sequence().sequence.frames[2].points
    box = synthetic_sequence().tracks[0].boxes[2]
    cropped = crop_to_reach(sweep, box, margin=2.0)
    region = sweep[geometry.points_in_box(sweep[:, :3], box, margin=2.0), :3]
    assert len(region) > 100
    assert {tuple(p) for p in region} <= {tuple(p) for p in cropped}


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    centre=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
    size=st.tuples(st.floats(0.3, 12.0), st.floats(0.3, 4.0)),
    margin=st.floats(0.0, 6.0),
)
def test_crop_is_exactly_the_square_in_sweep_order(seed, centre, size, margin) -> None:
    rng = np.random.default_rng(seed)
    sweep = rng.uniform(-70, 70, size=(5000, 4)).astype(np.float32)
    box = np.array([centre[0], centre[1], 0.0, size[1], size[0], 1.5, rng.uniform(-np.pi, np.pi)])
    reach = np.float32(np.hypot(box[3] / 2 + margin, box[4] / 2 + margin) + 1e-2)
    inside = (np.abs(sweep[:, 0] - np.float32(box[0])) <= reach) & (np.abs(sweep[:, 1] - np.float32(box[1])) <= reach)
    cropped = crop_to_reach(sweep, box, margin)
    np.testing.assert_array_equal(cropped, sweep[inside, :3])  # the same points, in the sweep's order
    assert cropped.dtype == np.float32 and cropped.flags.c_contiguous


def test_collated_batch_matches_the_ground_truth() -> None:
    dataset = _dataset()
    picked = [0, 1, 2, 9, 10, 11]  # sequence "a": track 1's nine pairs, then track 2's
    samples = [dataset[i] for i in picked]
    inputs, targets = collate_pairs(samples, SEARCH)
    assert inputs.points.shape == (6, 256, 3) and targets.seg_label.shape == (6, 256)
    expected = np.stack([geometry.rtm_between(s.gt_prev, s.gt_cur) for s in samples])
    np.testing.assert_allclose(targets.motion_rtm.numpy(), expected, atol=1e-6)
    moving = [dataset.specs[i].track_id == 1 for i in picked]
    assert moving == [True] * 3 + [False] * 3
    assert targets.dynamic.tolist() == [int(m) for m in moving]  # 1 m/frame vs static
    assert torch.all(targets.seg_label[:, :128].sum(1) > 20)  # the target is found at t-1


def test_augmented_boxes_stay_consistent_with_their_points() -> None:
    augment = AugmentConfig(motion_probability=1.0, temporal_flip_probability=0.5)
    dataset = _dataset(augment)
    for index in range(len(dataset)):
        sample = dataset[index]
        for points, box in ((sample.prev_points, sample.gt_prev), (sample.cur_points, sample.gt_cur)):
            # 150 surface points per visible car, all still inside the (moved) box.
            assert geometry.points_in_box(points, box).sum() >= 150
        assert np.linalg.norm(sample.ref_box[:2] - sample.gt_prev[:2]) <= 0.3 * np.sqrt(2) + 1e-9


def test_samples_are_seeded_by_seed_epoch_and_index() -> None:
    dataset = _dataset(AugmentConfig())
    first = dataset[3]
    np.testing.assert_array_equal(dataset[3].ref_box, first.ref_box)
    assert not np.array_equal(dataset[4].ref_box, first.ref_box)
    dataset.set_epoch(1)
    assert not np.array_equal(dataset[3].ref_box, first.ref_box)
    assert not np.array_equal(_dataset(AugmentConfig(), seed=5)[3].ref_box, first.ref_box)



def test_collation_samples_points_by_the_samples_seeds_only() -> None:
    """The same samples give the same batch whatever the global torch RNG did in between; the
    same points under another sample seed are sampled differently (and again reproducibly)."""
    dataset = _dataset(AugmentConfig())
    samples = [dataset[3], dataset[0]]
    torch.manual_seed(0)
    batch_a = collate_pairs(samples, SEARCH)[0].points
    torch.manual_seed(1)
    batch_b = collate_pairs(samples, SEARCH)[0].points
    torch.testing.assert_close(batch_a, batch_b, rtol=0, atol=0)
    reseeded_samples = [replace(samples[0], seed=samples[0].seed + 1), samples[1]]
    reseeded = collate_pairs(reseeded_samples, SEARCH)[0].points
    assert not torch.equal(reseeded[0], batch_a[0])
    torch.testing.assert_close(reseeded, collate_pairs(reseeded_samples, SEARCH)[0].points, rtol=0, atol=0)


def test_worker_processes_give_the_same_batches() -> None:
    dataset = _dataset(AugmentConfig())
    collator = PairCollator(SEARCH)

    def batches(workers: int) -> list[torch.Tensor]:
        loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=workers, collate_fn=collator)
        return [inputs.points for inputs, _ in loader]

    for serial, parallel in zip(batches(0), batches(2), strict=True):
        torch.testing.assert_close(serial, parallel)
