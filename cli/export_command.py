"""`autolabel export-mcap` (a KITTI sequence and its boxes, for review in Foxglove) and
`autolabel inspect-mcap` (what the MCAP reader finds in a recording).

Bad input (autolabel.errors.InputError) prints ``error: FILE[:LINE]: reason`` on stderr and exits 2,
here as well as through ``cli.main``, so the exit code does not depend on how the app is run.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import typer
from tqdm import tqdm

from autolabel.data.foxglove_export import BOXES_TOPIC, POINTS_TOPIC, write_foxglove_mcap
from autolabel.data.kitti import read_kitti_sequence, read_labels
from autolabel.data.kitti_calib import read_calib
from autolabel.data.mcap_reader import read_mcap_frames
from autolabel.data.types import Frame, FrameSource, Sequence
from autolabel.errors import InputError


def register(app: typer.Typer) -> None:
    """Add ``export-mcap`` and ``inspect-mcap`` to ``app``."""
    app.command("export-mcap")(export_mcap)
    app.command("inspect-mcap")(inspect_mcap)


def export_mcap(
    data: Path = typer.Option(..., "--data", help="KITTI tracking root (the devkit's training/ folder)."),
    sequence: str = typer.Option(..., "--sequence", help="Sequence name, e.g. 0000."),
    labels: Path | None = typer.Option(
        None, "--labels", help="label_02-format file to draw instead of the sequence's ground truth."
    ),
    out: Path = typer.Option(..., "--out", help="MCAP file to write (replaced atomically)."),
    frame_id: str = typer.Option("lidar", "--frame-id", help="Coordinate frame named in the messages."),
) -> None:
    """Write a sequence's sweeps and boxes to an MCAP file that Foxglove opens."""
    with _input_errors_exit_2():
        labelled = read_kitti_sequence(data, sequence)
        tracks = list(labelled.tracks)
        if labels is not None:
            tracks = read_labels(labels, read_calib(data / "calib" / f"{sequence}.txt"))
        frames = labelled.sequence.frames
        with tqdm(total=len(frames), desc=f"export {sequence}", unit="frame", file=sys.stderr) as bar:
            progress = Sequence(labelled.sequence.name, _ProgressFrames(frames, bar))
            export = write_foxglove_mcap(out, progress, tracks, frame_id=frame_id)
    typer.echo(
        f"wrote {export.path}: {export.frames} frames on {POINTS_TOPIC}, "
        f"{export.boxes} boxes of {len(tracks)} tracks on {BOXES_TOPIC}"
    )


def inspect_mcap(
    path: Path = typer.Argument(..., help="MCAP recording."),
    topic: str | None = typer.Option(None, "--topic", help="Point-cloud topic (default: the busiest)."),
) -> None:
    """List a recording's point-cloud topics and what reading one gives (frames, dropped points)."""
    with _input_errors_exit_2():
        read = read_mcap_frames(path, topic=topic)
    for candidate in read.topics:
        mark = "*" if candidate.topic == read.topic else " "
        typer.echo(f"{mark} {candidate.topic}  {candidate.schema_name}  {candidate.messages} messages")
    times = [frame.timestamp for frame in read.frames]
    kept = sum(len(frame.points) for frame in read.frames)
    typer.echo(
        f"{read.topic}: {read.messages} frames over {times[-1] - times[0]:.3f} s (log time), "
        f"channels {', '.join(read.channels)}; {read.raw_points} points, {kept} kept, "
        f"{read.dropped_zero} dropped at (0, 0, 0), {read.dropped_nonfinite} dropped non-finite"
    )


class _ProgressFrames:
    """A FrameSource that ticks a progress bar as each frame is read."""

    def __init__(self, frames: FrameSource, bar: tqdm) -> None:
        self.frames, self.bar = frames, bar

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Frame:
        frame = self.frames[index]
        self.bar.update(1)
        return frame


@contextmanager
def _input_errors_exit_2() -> Iterator[None]:
    try:
        yield
    except InputError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
