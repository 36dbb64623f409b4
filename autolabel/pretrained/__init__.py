"""The tracker that ships with autolabel: the cpu-wide preset trained on simulated data.

``shipped_checkpoint()`` is the file ``m2track_cpu_wide.pt`` of this package (package data, found
through importlib.resources, so it is there from a source checkout, an editable install or a
wheel). ``autolabel pretrain`` (cli.pretrain_command, ``make pretrained``) rebuilds it with
``autolabel.pretrained.recipe``; the flows register it on first use (flows.pretrained).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED_FILE = "m2track_cpu_wide.pt"
SHIPPED_PRESET = "cpu-wide"


def shipped_checkpoint() -> Path:
    """Path of the shipped checkpoint inside the installed package (it may be absent in a bare tree)."""
    # An editable install or a wheel unpacked on disk: files() is a real folder, no extraction needed.
    return Path(str(resources.files(__name__) / SHIPPED_FILE))
