"""The shipped tracker (autolabel/pretrained/m2track_cpu_wide.pt): package data that loads and scores as recorded."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch

from autolabel.data.types import CATEGORIES
from autolabel.errors import ConfigError
from autolabel.model.config import model_preset
from autolabel.pretrained import SHIPPED_PRESET, shipped_checkpoint
from autolabel.pretrained.evaluation import sequences_fingerprint
from autolabel.pretrained.recipe import PretrainRecipe, eval_set, recipe_from, score
from autolabel.train.checkpoint import LoadedCheckpoint, load_checkpoint

# Success / Precision are percentages (0-100); the one-step error is in metres.
SCORE_TOLERANCE, ERROR_TOLERANCE_M = 0.5, 0.01
# Where the quick set's sweeps are not bit-identical to the recording machine's: another CPU family
# simulates points that differ in their last bits (the same in every run there and with numpy's AVX2
# kernels off, so most likely open3d's ray casting, whose Embree kernels follow the instruction set),
# and tracking amplifies that on small sets. Measured on an AMD
# EPYC without AVX-512 against the AVX-512 recording: counts exact, at most 5.2 points apart
# (Pedestrian Success 76.8 -> 82.0, 2 tracks), the median one-step error 2.2 mm apart.
OTHER_CPU_SCORE_TOLERANCE, OTHER_CPU_ERROR_TOLERANCE_M = 10.0, 0.02


@pytest.fixture(scope="module")
def shipped() -> LoadedCheckpoint:
    path = shipped_checkpoint()
    if not path.is_file():
        pytest.fail(f"{path} is missing: build it with `make pretrained` (it is committed to git)")
    return load_checkpoint(path)


@pytest.fixture
def recorded_threads(shipped: LoadedCheckpoint) -> Iterator[int]:
    """Torch runs on the thread count the metrics were recorded with (and is faster on a busy 2-core box)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(recipe_from(shipped.meta.provenance).threads)
    yield torch.get_num_threads()
    torch.set_num_threads(threads)


def test_the_shipped_checkpoint_is_a_small_self_describing_cpu_model_of_all_four_categories(
    shipped: LoadedCheckpoint,
) -> None:
    assert shipped_checkpoint().stat().st_size < 5e6
    assert shipped.model_config == model_preset(SHIPPED_PRESET)
    assert shipped.meta.data.categories == CATEGORIES and shipped.meta.data.fingerprint
    recipe = recipe_from(shipped.meta.provenance)
    assert shipped.meta.epoch == min(recipe.epochs, recipe.steps)
    assert shipped.meta.optimizer_state is None  # nobody resumes it; it would triple the file
    for name in ("loss", "heldout_success", "heldout_precision", "heldout_median_one_step_error_m", "quick_success"):
        assert name in shipped.meta.metrics
    assert shipped.meta.provenance["train_set_sha256"].startswith("sha256:")


def test_the_shipped_checkpoint_reproduces_its_recorded_quick_metrics(
    shipped: LoadedCheckpoint, recorded_threads: int
) -> None:
    """Re-run the recorded evaluation of the quick set (the held-out seed's first sequence, 8 sweeps).

    Tolerance: 0.5 points of Success / Precision (0-100) and 1 cm of median one-step error; counts
    exactly. The metrics were recorded by this code with the same seeds, deterministic kernels and
    thread count, and reproduce bit for bit on the machine that made them (also at 2 threads,
    measured); the margin absorbs another CPU or BLAS build, whose float summation order moves
    boxes by micrometres and may flip one of the ~250 frames past an IoU threshold (a few
    hundredths of a point each). A larger gap means the model, tracking or search-region code
    changed since the checkpoint was trained: rebuild it with `make pretrained`. Where the
    sweeps themselves come out different (another CPU family), the margins are wider.
    """
    recipe = recipe_from(shipped.meta.provenance)
    quick = eval_set(recipe, quick=True)
    # Bit-identical sweeps: the recording's exact conditions, so the tight tolerances hold. Otherwise
    # the simulation differs in floating point (another CPU) or in substance (a simulator change):
    # the counts must still match exactly and the scores within the other-CPU margins.
    same_data = sequences_fingerprint(quick) == shipped.meta.provenance["quick_set_sha256"]
    score_tolerance = SCORE_TOLERANCE if same_data else OTHER_CPU_SCORE_TOLERANCE
    error_tolerance = ERROR_TOLERANCE_M if same_data else OTHER_CPU_ERROR_TOLERANCE_M
    recorded = {k: v for k, v in shipped.meta.metrics.items() if k.startswith("quick_")}
    again = score(shipped, {"quick": quick})
    assert sorted(again) == sorted(recorded)
    where = "" if same_data else " (the quick set is not bit-identical here: another CPU, or the simulator changed)"
    for name, value in recorded.items():
        if name.endswith(("_tracks", "_frames", "_pairs")):
            assert again[name] == value, name + where
        elif name.endswith("_error_m"):
            assert again[name] == pytest.approx(value, abs=error_tolerance), name + where
        else:
            assert again[name] == pytest.approx(value, abs=score_tolerance), name + where


@pytest.mark.parametrize("field", ["steps", "train_sequences", "quick_frames"])
def test_a_recipe_with_nothing_to_do_is_a_config_error(field: str) -> None:
    with pytest.raises(ConfigError, match=f"PretrainRecipe.{field}|at least 2 frames"):
        PretrainRecipe(**{field: 0})
