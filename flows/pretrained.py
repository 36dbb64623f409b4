"""The shipped tracker as a model of the store, registered on first use.

    model_id = shipped_model(store)        # "pretrained-cpu-wide-<first 12 hex of its sha256>"
    model_id = default_model(model_id, checkpoint, store_root)   # the flows' fallback

``autolabel/pretrained/m2track_cpu_wide.pt`` (rebuilt by ``autolabel pretrain``) is the model that
``auto_label`` and ``auto_label_kitti`` use when given neither a model id nor a checkpoint, and
that SEMIM adaptation (``auto-label --adapt``, the ``semim`` command) starts from instead of
pre-training. Its id is named by its content, so the same file is one model in every store and
a rebuilt file is a new model: registering it again writes nothing (register_model is
idempotent, the checkpoint copy is kept). The store gets its own copy of the file, so a model
row never points into a source tree that may change.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from autolabel.config import config_to_dict
from autolabel.errors import InputError
from autolabel.pretrained import SHIPPED_PRESET, shipped_checkpoint
from autolabel.train.checkpoint import load_checkpoint
from flows.settings import load_settings, settings_store
from storage.layout import MissingFromStore, Store
from storage.models import copy_checkpoint, get_model, register_model

SHIPPED_ID_PREFIX = f"pretrained-{SHIPPED_PRESET}"
_READ_CHUNK = 1 << 20


def shipped_model_id(checkpoint: Path) -> str:
    """``pretrained-cpu-wide-<first 12 hex digits of the file's sha256>``: the same bytes, the same id."""
    digest = hashlib.sha256()
    with open(checkpoint, "rb") as handle:
        while chunk := handle.read(_READ_CHUNK):
            digest.update(chunk)
    return f"{SHIPPED_ID_PREFIX}-{digest.hexdigest()[:12]}"


def shipped_model(store: Store, checkpoint: Path | None = None) -> str:
    """Register the shipped checkpoint (or ``checkpoint``) in ``store`` unless it is there; -> its model id.

    InputError when the file is missing (a tree without it: run ``make pretrained``) or unreadable.
    """
    path = checkpoint or shipped_checkpoint()
    if not path.is_file():
        raise InputError(path, "no shipped model: build it with `make pretrained`, or give --model or --checkpoint")
    model_id = shipped_model_id(path)
    try:
        get_model(store, model_id)
        return model_id  # registered before: nothing is read or written
    except MissingFromStore:
        pass
    loaded = load_checkpoint(path)  # a file that does not load is never registered
    config = {
        "source": "shipped",
        "preset": SHIPPED_PRESET,
        "model": config_to_dict(loaded.model_config),
        "train": config_to_dict(loaded.train_config),
        "data_fingerprint": loaded.meta.data.fingerprint,
        "provenance": loaded.meta.provenance,
    }
    copy = copy_checkpoint(store, model_id, path)
    register_model(store, model_id, copy, config, metrics=loaded.meta.metrics)
    return model_id


def default_model(model_id: str | None, checkpoint: str | None, store_root: str | None) -> str | None:
    """``model_id``; the shipped model's id (registered in the flows' store) when neither it nor a
    ``checkpoint`` is given; None when only the checkpoint is."""
    if model_id is not None or checkpoint is not None:
        return model_id
    return shipped_model(settings_store(load_settings(store_root)))
