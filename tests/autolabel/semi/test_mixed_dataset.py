"""The mixed SEMIM dataset: weights, delete-cut-paste probability and effect, cycle flags, batching."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from autolabel.data.types import LabelledSequence
from autolabel.geometry import points_in_box, rtm_between
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.delete_cut_paste import MotionAugmentConfig, viewing_mismatch
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset, pseudo_pair_specs
from autolabel.train.augment import AugmentConfig
from autolabel.train.dataset import PairDataset
from autolabel.train.pairs import PairConfig, build_pair_specs
from tests.autolabel.semi.pseudo_scenes import labelled_and_pseudo

SEARCH = SearchRegionConfig(n_prev=64, n_cur=64)
LAMBDA = 0.1


@pytest.fixture(scope="module")
def scenes() -> tuple[LabelledSequence, LabelledSequence]:
    return labelled_and_pseudo()


def _dataset(scenes, probability: float = 0.5, augment: AugmentConfig | None = None, seed: int = 0,
             candidates: int = 1, **kw):  # fmt: skip
    labelled, pseudo = scenes
    return MixedPairDataset(
        [labelled], [pseudo], build_pair_specs([labelled]), pseudo_pair_specs([pseudo], PairConfig(), LAMBDA),
        augment, SEARCH, MotionAugmentConfig(probability=probability, source_candidates=candidates), seed=seed, **kw,
    )  # fmt: skip


def test_labelled_pairs_weigh_one_and_pseudo_pairs_lambda(scenes) -> None:
    dataset = _dataset(scenes, augment=AugmentConfig())
    assert dataset.n_labelled == 27 and len(dataset) == 54  # 3 tracks x (5 + 4) pairs each
    samples = [dataset[i] for i in range(len(dataset))]
    labelled, pseudo = samples[:27], samples[27:]
    assert all(s.pair.weight == 1.0 and not s.unlabelled and not s.augmented and not s.cycle for s in labelled)
    assert all(s.pair.weight == LAMBDA and s.unlabelled for s in pseudo)
    assert all(s.pair.pair_id.startswith("pseudo:unl/") for s in pseudo)
    assert all(not s.pair.pair_id.startswith("pseudo:") for s in labelled)
    # Only the pseudo pairs that delete-cut-paste left alone enter the cycle loss.
    assert all(s.cycle == (not s.augmented) for s in pseudo)
    assert 0 < sum(s.augmented for s in pseudo) < len(pseudo)


def test_a_labelled_pair_is_exactly_pair_datasets_sample(scenes) -> None:
    labelled, _ = scenes
    dataset = _dataset(scenes, augment=AugmentConfig(), seed=3)
    plain = PairDataset([labelled], build_pair_specs([labelled]), AugmentConfig(), SEARCH, seed=3)
    dataset.set_epoch(2)
    plain.set_epoch(2)
    for index in range(dataset.n_labelled):
        mine, theirs = dataset[index].pair, plain[index]
        for field in fields(theirs):
            np.testing.assert_array_equal(getattr(mine, field.name), getattr(theirs, field.name), err_msg=field.name)


@pytest.mark.parametrize("probability", [0.0, 0.5, 1.0])
def test_delete_cut_paste_runs_with_probability_p(scenes, probability: float) -> None:
    dataset = _dataset(scenes, probability)
    draws = []
    for epoch in range(1, 5):
        dataset.set_epoch(epoch)
        draws += [dataset[i].augmented for i in range(dataset.n_labelled, len(dataset))]
    rate = float(np.mean(draws))
    if probability in (0.0, 1.0):  # every pseudo pair has a labelled source of its category
        assert rate == probability
    else:  # 108 draws: a standard deviation of 0.048 around 0.5
        assert 0.3 < rate < 0.7, rate
    dataset.set_epoch(1)
    again = [dataset[i].augmented for i in range(dataset.n_labelled, len(dataset))]
    assert again == draws[: len(again)]  # the same epoch draws the same


def _stray_points(points: np.ndarray, region: np.ndarray, box: np.ndarray) -> int:
    """Points inside ``region`` scaled by gamma = 1.25 but more than 2 cm outside ``box``."""
    near = points_in_box(points, region, scale=1.25)
    return int((near & ~points_in_box(points, box, margin=0.02)).sum())


def test_delete_cut_paste_aligns_points_with_the_pseudo_boxes_and_keeps_their_motion(scenes) -> None:
    labelled, pseudo = scenes
    sizes = {tuple(t.boxes[0, 3:6]) for t in labelled.tracks if t.category == "Car"}
    untouched, pasted = _dataset(scenes, probability=0.0), _dataset(scenes, probability=1.0)
    cars = [i for i in range(27, 54) if pseudo.tracks[untouched.specs[i].track_index].category == "Car"]
    for index in cars:
        spec = pasted.specs[index]
        track = pseudo.tracks[spec.track_index]
        dest_prev, dest_cur = track.box_at(spec.prev_frame), track.box_at(spec.cur_frame)
        before, after = untouched[index].pair, pasted[index].pair
        # Misaligned pseudo labels: real target points lie outside the box. After delete-cut-paste
        # the gamma-scaled pseudo box holds only the pasted object, which fits its resized box.
        assert _stray_points(before.prev_points, dest_prev, dest_prev) > 10
        assert _stray_points(after.prev_points, dest_prev, after.gt_prev) == 0
        assert _stray_points(after.cur_points, dest_cur, after.gt_cur) == 0
        assert points_in_box(after.prev_points, after.gt_prev).sum() > 50
        assert tuple(after.gt_prev[3:6]) in sizes  # resized to a labelled car
        np.testing.assert_allclose(after.gt_prev[[0, 1, 2, 6]], dest_prev[[0, 1, 2, 6]])
        np.testing.assert_allclose(rtm_between(after.gt_prev, after.gt_cur), rtm_between(dest_prev, dest_cur),
                                   atol=1e-12)  # fmt: skip
        assert after.weight == LAMBDA


def test_delete_cut_paste_on_cropped_sweeps_equals_it_on_whole_sweeps(scenes, monkeypatch) -> None:
    # The dataset crops the destination and source sweeps before delete-cut-paste (for speed): the
    # augmented pairs must be exactly those of the same operation on whole sweeps.
    dataset = _dataset(scenes, probability=1.0, augment=AugmentConfig(), candidates=4)
    pseudo = range(dataset.n_labelled, len(dataset))
    cropped = [dataset[i] for i in pseudo]
    whole_sweep = lambda points, box, margin: np.ascontiguousarray(points[:, :3], dtype=np.float32)  # noqa: E731
    monkeypatch.setattr("autolabel.semi.mixed_dataset.crop_to_reach", whole_sweep)
    whole = [dataset[i] for i in pseudo]
    assert sum(s.augmented for s in cropped) > 20
    for a, b in zip(cropped, whole, strict=True):
        assert a.augmented == b.augmented
        for field in ("prev_points", "cur_points", "ref_box", "gt_prev", "gt_cur"):
            np.testing.assert_array_equal(getattr(a.pair, field), getattr(b.pair, field))


def test_matched_sources_paste_the_labelled_car_the_sensor_sees_most_alike(scenes) -> None:
    labelled, pseudo = scenes
    cars = [t for t in labelled.tracks if t.category == "Car"]
    assert len(cars) == 2 and tuple(cars[0].boxes[0, 3:6]) != tuple(cars[1].boxes[0, 3:6])
    uniform, matched = _dataset(scenes, probability=1.0), _dataset(scenes, probability=1.0, candidates=32)
    chosen = {"uniform": [], "matched": [], "best": []}
    for index in range(uniform.n_labelled, len(uniform)):
        spec = uniform.specs[index]
        dest = pseudo.tracks[spec.track_index]
        if dest.category != "Car":
            continue
        like = dest.box_at(spec.prev_frame)
        # The car whose boxes (any frame with a next one) the sensor sees most like the destination.
        closest = [min(viewing_mismatch(like, box) for box in car.boxes[:-1]) for car in cars]
        chosen["best"].append(int(np.argmin(closest)))
        for name, dataset in (("uniform", uniform), ("matched", matched)):
            size = tuple(dataset[index].pair.gt_prev[3:6])
            chosen[name].append([tuple(car.boxes[0, 3:6]) for car in cars].index(size))
    best = np.array(chosen["best"])
    assert np.mean(np.array(chosen["matched"]) == best) == 1.0
    assert 0.2 < np.mean(np.array(chosen["uniform"]) == best) < 0.9  # a coin between the two cars


def test_gt_based_variant_pastes_another_track_into_labelled_pairs(scenes) -> None:
    labelled, _ = scenes
    dataset = _dataset(scenes, probability=1.0, gt_motion_augment=True)
    for index in range(dataset.n_labelled):
        spec, sample = dataset.specs[index], dataset[index]
        own = labelled.tracks[spec.track_index]
        assert sample.pair.weight == 1.0 and not sample.unlabelled and not sample.cycle
        if own.category == "Car":  # the other car's size, never its own
            other = [t for t in labelled.tracks if t.category == "Car" and t.track_id != own.track_id][0]
            assert sample.augmented
            np.testing.assert_array_equal(sample.pair.gt_prev[3:6], other.boxes[0, 3:6])
        else:  # the only pedestrian: no other track to take an object from
            assert not sample.augmented


def test_labelled_cycle_flags_labelled_pairs_too(scenes) -> None:
    dataset = _dataset(scenes, probability=0.0, labelled_cycle=True)
    assert all(dataset[i].cycle for i in range(len(dataset)))


def test_collator_batches_the_pairs_and_the_cycle_samples(scenes) -> None:
    dataset = _dataset(scenes, augment=AugmentConfig())
    samples = [dataset[i] for i in (0, 1, 30, 31, 32, 40, 41, 50)]
    batch = MixedCollator(SEARCH)(samples).to("cpu")
    assert batch.inputs.points.shape == (8, 128, 3)
    torch.testing.assert_close(batch.targets.weight, torch.tensor([s.pair.weight for s in samples]))
    assert batch.unlabelled.tolist() == [s.unlabelled for s in samples]
    assert batch.augmented.tolist() == [s.augmented for s in samples]
    cycle = [s for s in samples if s.cycle]
    assert batch.cycle.tolist() == [s.cycle for s in samples] and len(batch.cycle_start_points) == len(cycle) > 0
    for k, sample in enumerate(cycle):
        np.testing.assert_array_equal(batch.cycle_start_points[k].numpy(), sample.pair.prev_points)
        np.testing.assert_array_equal(batch.cycle_start_boxes[k].numpy(), sample.pair.ref_box)
    # A cycle sample's points reach cycle_reach (2 m) farther than the search region's crop.
    for sample, extra in ((samples[0], 0.0), (cycle[0], 2.0)):
        box = sample.pair.ref_box
        reach = float(np.hypot(box[3] / 2 + SEARCH.margin + extra, box[4] / 2 + SEARCH.margin + extra)) + 1e-2
        farthest = np.abs(sample.pair.prev_points[:, :2] - box[:2]).max()
        assert reach - 0.5 < farthest <= reach + 1e-5, (farthest, reach)
    assert MixedCollator(SEARCH)(samples).cycle_seed == batch.cycle_seed  # seeded by the samples
