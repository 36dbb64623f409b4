"""API keys for the HTTP service: created by ``autolabel keys create``, checked on every request.

A key reads ``al_<key_id>_<secret>``: ``key_id`` is 12 hex characters that name the key (``keys
list`` shows it, ``keys revoke`` takes it), ``secret`` 43 url-safe characters (32 random bytes).
Only a SHA-256 digest of the whole key is stored, one JSON file per key::

    ROOT/_api_keys/<key_id>.json   {"key_id", "name", "scope", "created_at", "sha256"}

written atomically (temp file + os.replace), so two ``keys create`` never lose each other's key
and a reader never sees half a file. A fast hash is enough because the key is 256 random bits,
not a password a person chose. Scopes: ``read`` (every GET) and ``write`` (read, plus starting
runs, storing corrections and writing exports).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import secrets
import threading
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from storage.atomic import write_bytes_atomic
from storage.layout import Store
from storage.s3_store import S3Store

Scope = Literal["read", "write"]
SCOPES: tuple[str, ...] = ("read", "write")
KEYS_DIR = "_api_keys"
_KEY = re.compile(r"^al_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")
_KEY_NAME = re.compile(r"^[\w .@+-]{1,64}$")


@dataclass(frozen=True)
class ApiKey:
    """One stored key: its id, a person-chosen name, its scope, when it was made, its digest."""

    key_id: str
    name: str
    scope: Scope
    created_at: str  # ISO 8601, UTC
    sha256: str

    def allows(self, scope: Scope) -> bool:
        """True when this key may do what ``scope`` needs (write includes read)."""
        return self.scope == "write" or scope == "read"


def keys_dir(store: Store) -> Path:
    return store.root / KEYS_DIR


def _digest(key: str) -> str:
    return hashlib.sha256(key.encode("ascii")).hexdigest()


def create_key(store: Store, scope: str, name: str | None = None) -> tuple[ApiKey, str]:
    """Make and store a new key; returns (its record, the key itself, which is never stored).

    ValueError for an unknown scope or a name outside letters, digits, space and ``_.@+-``.
    """
    if scope not in SCOPES:
        raise ValueError(f"scope {scope!r} is not one of {', '.join(SCOPES)}")
    key_id = secrets.token_hex(6)
    name = name if name is not None else f"key-{key_id}"
    if not _KEY_NAME.match(name):
        raise ValueError(f"key name {name!r}: use 1-64 letters, digits, spaces or _.@+-")
    key = f"al_{key_id}_{secrets.token_urlsafe(32)}"
    record = ApiKey(key_id, name, scope, datetime.now(UTC).isoformat(), _digest(key))  # type: ignore[arg-type]
    body = json.dumps(asdict(record), indent=1).encode()
    if isinstance(store, S3Store):
        if not store.objects.put_if_absent(_object_key(key_id), body):
            return create_key(store, scope, name)
        return record, key
    folder = keys_dir(store)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key_id}.json"
    if path.exists():  # 48 random bits: practically never, but never overwrite a key
        return create_key(store, scope, name)
    write_bytes_atomic(path, body)
    path.chmod(0o600)
    return record, key


def _object_key(key_id: str) -> str:
    """Where a store on object storage keeps key ``key_id``'s record."""
    return f"{KEYS_DIR}/{key_id}.json"


def _parse_record(text: str | bytes) -> ApiKey | None:
    try:
        record = ApiKey(**json.loads(text))
    except (ValueError, TypeError):
        return None
    return record if record.scope in SCOPES else None


def _read_record(path: Path) -> ApiKey | None:
    try:
        return _parse_record(path.read_text())
    except OSError:
        return None


def _read_object(store: S3Store, key_id: str) -> ApiKey | None:
    try:
        return _parse_record(store.objects.get(_object_key(key_id)))
    except FileNotFoundError:
        return None


def list_keys(store: Store) -> list[ApiKey]:
    """Every stored key, oldest first (digests included, keys themselves are not stored)."""
    if isinstance(store, S3Store):
        ids = [info.key.rsplit("/", 1)[-1].removesuffix(".json") for info in store.objects.list(f"{KEYS_DIR}/")]
        records = [_read_object(store, key_id) for key_id in ids]
    else:
        records = [_read_record(path) for path in sorted(keys_dir(store).glob("*.json"))]
    return sorted((r for r in records if r is not None), key=lambda r: r.created_at)


def revoke_key(store: Store, key_id: str) -> bool:
    """Delete key ``key_id``; False when there is no such key."""
    if not re.fullmatch(r"[0-9a-f]{12}", key_id):
        return False
    if isinstance(store, S3Store):
        if _read_object(store, key_id) is None:
            return False
        store.objects.delete([_object_key(key_id)])
        return True
    path = keys_dir(store) / f"{key_id}.json"
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    return True


class KeyRing:
    """Checks presented keys against the store's key files; safe to share between threads.

    Each check stats the key's file (so a revoked key stops working at once) and parses it only
    when the file changed since the last check.
    """

    def __init__(self, store: Store) -> None:
        self.store = store
        self.folder = keys_dir(store)
        self._parsed: dict[str, tuple[int, int, ApiKey | None]] = {}
        self._lock = threading.Lock()

    def verify(self, presented: str) -> ApiKey | None:
        """The key's record when ``presented`` is a stored, unrevoked key; else None."""
        match = _KEY.match(presented)
        if match is None:
            return None
        if isinstance(self.store, S3Store):  # one GET: a revoked key stops working at once there too
            record = _read_object(self.store, match.group(1))
            return record if record is not None and hmac.compare_digest(record.sha256, _digest(presented)) else None
        path = self.folder / f"{match.group(1)}.json"
        try:
            stat = path.stat()
        except OSError:
            return None
        with self._lock:
            cached = self._parsed.get(match.group(1))
        if cached is not None and cached[:2] == (stat.st_ino, stat.st_mtime_ns):
            record = cached[2]
        else:
            record = _read_record(path)
            with self._lock:
                self._parsed[match.group(1)] = (stat.st_ino, stat.st_mtime_ns, record)
        if record is None or not hmac.compare_digest(record.sha256, _digest(presented)):
            return None
        return record
