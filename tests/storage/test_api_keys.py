"""API keys: created once, stored only as digests, verified, listed and revoked."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path

import pytest

from storage.api_keys import KeyRing, create_key, keys_dir, list_keys, revoke_key
from storage.layout import open_store


def test_created_key_verifies_and_only_its_digest_is_stored(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    record, key = create_key(store, "read", "alice")
    assert re.fullmatch(r"al_[0-9a-f]{12}_[A-Za-z0-9_-]{43}", key)
    assert key.startswith(f"al_{record.key_id}_")
    stored = (keys_dir(store) / f"{record.key_id}.json").read_text()
    assert key not in stored and key.split("_", 2)[2] not in stored
    assert json.loads(stored)["scope"] == "read"
    assert (keys_dir(store) / f"{record.key_id}.json").stat().st_mode & 0o077 == 0
    ring = KeyRing(store)
    assert ring.verify(key) == record
    assert ring.verify(key[:-1] + ("x" if key[-1] != "x" else "y")) is None
    assert ring.verify("al_" + "0" * 12 + "_" + "a" * 43) is None
    assert ring.verify("../../etc/passwd") is None


def test_scopes(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    read, _ = create_key(store, "read")
    write, _ = create_key(store, "write")
    assert read.allows("read") and not read.allows("write")
    assert write.allows("read") and write.allows("write")
    with pytest.raises(ValueError, match="scope"):
        create_key(store, "admin")
    with pytest.raises(ValueError, match="name"):
        create_key(store, "read", "../etc")


def test_list_and_revoke(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    first, key = create_key(store, "read", "one")
    second, _ = create_key(store, "write", "two")
    assert [k.name for k in list_keys(store)] == ["one", "two"]
    ring = KeyRing(store)
    assert ring.verify(key) is not None
    assert revoke_key(store, first.key_id)
    assert ring.verify(key) is None
    assert not revoke_key(store, first.key_id)
    assert not revoke_key(store, "../" + second.key_id)
    assert [k.key_id for k in list_keys(store)] == [second.key_id]


def test_concurrent_creations_lose_no_key(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    keys: list[str] = []
    threads = [threading.Thread(target=lambda: keys.append(create_key(store, "read")[1])) for _ in range(20)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    ring = KeyRing(store)
    assert len(list_keys(store)) == 20
    assert all(ring.verify(key) is not None for key in keys)
