"""api.limits on its own (the body-size middleware over a bare ASGI app, the per-key token bucket
on a hand-driven clock) and the budgets the routes spend: runs, corrections and exports answer
429 with Retry-After once a key's budget is spent, and another key is not affected.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from api.errors import TooManyRequests
from api.limits import BodySizeLimit, KeyRateLimiter
from storage.api_keys import create_key
from tests.api.conftest import make_env


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_bucket_allows_the_burst_then_refills_at_the_rate() -> None:
    clock = Clock()
    limiter = KeyRateLimiter("corrections", per_minute=6, burst=2, clock=clock)  # one per 10 s
    limiter.take("k1")
    limiter.take("k1")
    with pytest.raises(TooManyRequests) as refused:
        limiter.take("k1")
    assert refused.value.retry_after_s == 10 and "too many corrections" in str(refused.value)
    limiter.take("k2")  # buckets are per key
    clock.now += 9.0
    with pytest.raises(TooManyRequests) as still:
        limiter.take("k1")
    assert still.value.retry_after_s == 1  # 0.9 of a token is there: one more second
    clock.now += 1.0
    limiter.take("k1")
    clock.now += 3600.0  # a long pause refills to the burst, never beyond it
    limiter.take("k1")
    limiter.take("k1")
    with pytest.raises(TooManyRequests):
        limiter.take("k1")


async def _echo_app(scope: dict, receive: object, send: object) -> None:
    """A bare ASGI app answering 200 with the length of the body it read."""
    size = 0
    while True:
        message = await receive()  # type: ignore[operator]
        size += len(message.get("body", b""))
        if not message.get("more_body", False):
            break
    await send({"type": "http.response.start", "status": 200, "headers": []})  # type: ignore[operator]
    await send({"type": "http.response.body", "body": str(size).encode()})  # type: ignore[operator]


def _call(max_bytes: int, chunks: list[bytes], length: str | None, method: str = "POST") -> tuple[int, bytes]:
    """Run BodySizeLimit(_echo_app) on one request; -> (status, body)."""
    headers = [] if length is None else [(b"content-length", length.encode())]
    scope = {"type": "http", "method": method, "headers": headers}
    pending = [
        {"type": "http.request", "body": chunk, "more_body": i < len(chunks) - 1} for i, chunk in enumerate(chunks)
    ]
    sent: list[dict] = []

    async def receive() -> dict:
        return pending.pop(0) if pending else {"type": "http.disconnect"}

    async def send(message: dict) -> None:
        sent.append(message)

    asyncio.run(BodySizeLimit(_echo_app, max_bytes=max_bytes)(scope, receive, send))
    return sent[0]["status"], b"".join(m.get("body", b"") for m in sent[1:])


def test_body_limit_on_declared_and_chunked_bodies() -> None:
    assert _call(10, [b"0123456789"], "10") == (200, b"10")
    status, body = _call(10, [b"01234567890"], "11")
    assert status == 413 and b"larger than 10 bytes" in body
    assert _call(10, [b"x"], "ten")[0] == 413  # a length that is not a number
    # No length declared: counted while read, replayed whole when within the limit.
    assert _call(10, [b"01234", b"56789"], None) == (200, b"10")
    assert _call(10, [b"012345", b"67890"], None)[0] == 413
    assert _call(10, [b""], None, method="GET") == (200, b"0")


def test_corrections_past_the_budget_are_429(tmp_path: Path) -> None:
    env = make_env(tmp_path, correction_burst=2, corrections_per_minute=1)
    box = {"frame": 1, "x": 1.0, "y": 2.0, "z": 0.0, "w": 2.0, "l": 4.0, "h": 1.5, "yaw": 0.0}
    path = "/tracks/synth:s1:run-r1:1/corrections"
    codes = [env.client.post(path, json={"boxes": [box]}, headers=env.write).status_code for _ in range(3)]
    assert codes == [201, 201, 429]
    refused = env.client.post(path, json={"boxes": [box]}, headers=env.write)
    assert "too many corrections" in refused.json()["detail"] and int(refused.headers["retry-after"]) >= 1
    _, other = create_key(env.store, "write", "other")
    assert env.client.post(path, json={"boxes": [box]}, headers={"X-API-Key": other}).status_code == 201


def test_exports_past_the_budget_are_429(tmp_path: Path) -> None:
    env = make_env(tmp_path, export_burst=3, exports_per_minute=1)
    download = "/sequences/synth:s1/export?format=openlabel&run_id=r1"
    assert [env.client.get(download, headers=env.read).status_code for _ in range(3)] == [200] * 3
    refused = env.client.get(download, headers=env.read)
    assert refused.status_code == 429 and "too many exports" in refused.json()["detail"]
    assert int(refused.headers["retry-after"]) >= 1
    # Written exports spend the same budget, of the writing key.
    write = {"format": "kitti", "target": "a.txt", "run_id": "r1", "overwrite": True}
    codes = [
        env.client.post("/sequences/synth:s1/exports", json=write, headers=env.write).status_code for _ in range(4)
    ]
    assert codes == [201, 201, 201, 429]
