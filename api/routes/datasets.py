"""GET /datasets and GET /datasets/{dataset}/sequences."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from api.auth import ReadKey
from api.deps import StateDep
from api.errors import error_responses
from api.ids import DATASET_PATTERN, sequence_id
from api.schemas.catalog import DatasetList, DatasetPublic, SequenceList, SequencePublic
from storage.datasets import SequenceInfo, list_datasets, list_sequences
from storage.layout import MissingFromStore

router = APIRouter(tags=["datasets"])


def sequence_public(info: SequenceInfo) -> SequencePublic:
    return SequencePublic(
        id=sequence_id(info.dataset, info.name),
        dataset=info.dataset,
        name=info.name,
        num_frames=info.num_frames,
        num_missing=info.num_missing,
        num_empty=info.num_empty,
        num_points=info.num_points,
        channels=list(info.channels),
        source_format=info.source_format,
        ingested_at=info.ingested_at,
    )


@router.get("/datasets", response_model=DatasetList, responses=error_responses(401, 403, 503))
def get_datasets(_: ReadKey, state: StateDep) -> DatasetList:
    """Every dataset with at least one ingested sequence."""
    items = [DatasetPublic(**vars(d)) for d in list_datasets(state.cursor(), store=state.store)]
    return DatasetList(items=items)


@router.get(
    "/datasets/{dataset}/sequences",
    response_model=SequenceList,
    responses=error_responses(401, 403, 404, 503),
)
def get_sequences(
    _: ReadKey,
    state: StateDep,
    dataset: Annotated[str, Path(pattern=DATASET_PATTERN, examples=["kitti"])],
) -> SequenceList:
    """The ingested sequences of one dataset, by name."""
    infos = list_sequences(state.cursor(), dataset)
    if not infos:
        raise MissingFromStore(f"no dataset {dataset!r} in the store")
    return SequenceList(dataset=dataset, items=[sequence_public(info) for info in infos])
