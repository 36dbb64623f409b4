"""MCAP downloads over real sockets (uvicorn in a thread): a download holds its export slot, and
so its temp file, until it is streamed and removed, so unread downloads cannot pile up temp files.

The sequence is large enough (about 16 MB of MCAP) that an unread download cannot finish into
the sockets' buffers, as the 6 unread downloads of issue 13 (70 MB of temp files) did not.
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn

from api.main import create_app
from api.settings import Settings
from storage.api_keys import create_key
from storage.ingest import ingest_sources
from storage.layout import open_store
from tests.api.conftest import make_track
from tests.storage.samples import random_frame, synthetic_source

FRAMES, POINTS = 20, 50_000  # 20 x 50k points x 16 bytes: about 16 MB of MCAP


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture()
def server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[int, str, Path]]:
    """(port, read key, temp folder of the downloads) of a live server over a big sequence."""
    store = open_store(tmp_path / "store")
    frames = [random_frame(i, POINTS) for i in range(FRAMES)]
    ingest_sources(
        store,
        "big",
        "synthetic",
        Path("/synthetic"),
        [synthetic_source("b1", frames, (make_track(1, range(FRAMES)),))],
        progress=False,
    )
    _, key = create_key(store, "read", "reader")
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    settings = Settings(store_root=store.root, data_roots=(tmp_path,), max_running_exports=2, export_burst=50)
    port = _free_port()
    uvi = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=uvi.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not uvi.started:
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.05)
    yield port, key, temp
    uvi.should_exit = True
    thread.join(timeout=30)


def _request(port: int, key: str) -> socket.socket:
    """Send GET .../export?format=mcap and read nothing; a small receive buffer stalls the sender."""
    client = socket.socket()
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    client.connect(("127.0.0.1", port))
    request = f"GET /sequences/big:b1/export?format=mcap HTTP/1.1\r\nHost: x\r\nX-API-Key: {key}\r\n\r\n"
    client.sendall(request.encode())
    return client


def _status(client: socket.socket) -> int:
    head = client.recv(64).decode("latin-1")
    return int(head.split(" ", 2)[1])


def _temp_folders(temp: Path) -> list[Path]:
    return sorted(temp.glob("autolabel-export-*"))


def _wait_for(condition: object, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_unread_downloads_hold_at_most_the_configured_temp_files(server: tuple[int, str, Path]) -> None:
    port, key, temp = server
    stalled = [_request(port, key) for _ in range(2)]
    assert [_status(client) for client in stalled] == [200, 200]
    # Both are written and stalled mid-stream; each holds its slot and its one temp file.
    later = [_request(port, key) for _ in range(4)]
    assert [_status(client) for client in later] == [429] * 4
    folders = _temp_folders(temp)
    assert len(folders) == 2
    assert sum(f.stat().st_size for folder in folders for f in folder.iterdir()) > 2 * 10_000_000
    for client in later:
        client.close()
    # Closing the stalled downloads ends their streams: the temp files go and the slots return.
    for client in stalled:
        client.close()
    _wait_for(lambda: not _temp_folders(temp))
    _wait_for(lambda: _status_of_new(port, key) == 200)


def _status_of_new(port: int, key: str) -> int:
    client = _request(port, key)
    try:
        return _status(client)
    finally:
        client.close()
