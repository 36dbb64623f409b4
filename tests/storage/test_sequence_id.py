"""DATASET:SEQUENCE ids: written and read back, and anything else refused with the form expected."""

from __future__ import annotations

import pytest

from storage.layout import check_name
from storage.sequence_id import SequenceRef, parse_sequence_id, sequence_id


def test_an_id_reads_back_as_its_dataset_and_sequence() -> None:
    assert sequence_id("kitti", "0000") == "kitti:0000"
    assert parse_sequence_id("kitti:0000") == SequenceRef("kitti", "0000")
    name = "a" * 128  # the longest store name
    assert parse_sequence_id(sequence_id(check_name("dataset", name), "s.1_x-2")) == (name, "s.1_x-2")


@pytest.mark.parametrize("text", ["kitti", "kitti:", ":0000", "a:b:c", "ki tti:0000", "_schema:0000", "a:" + "b" * 129])
def test_anything_but_two_store_names_is_refused(text: str) -> None:
    with pytest.raises(ValueError, match="is not DATASET:SEQUENCE"):
        parse_sequence_id(text)
