"""An S3-compatible bucket prefix, the object storage a store may live on (``s3://bucket/prefix``).

The endpoint and credentials come from the usual AWS variables: ``AWS_ENDPOINT_URL`` (or
``AWS_ENDPOINT_URL_S3``; unset: AWS itself), ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_SESSION_TOKEN`` and ``AWS_DEFAULT_REGION`` (default ``us-east-1``). Writes, listings and
deletes go through boto3, the only client that can put an object *only if it does not exist*
(``If-None-Match: *``), which is what makes a commit exclusive; Parquet files and frame bytes are
read through pyarrow's S3 filesystem, so that DuckDB scans them as pyarrow datasets with column
and row-group pruning. boto3 comes with the ``s3`` extra (``pip install -e '.[s3]'``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs

S3_SCHEME = "s3://"


class ObjectStoreError(OSError):
    """The object storage refused or failed a request (one line, naming the bucket and key)."""


def is_s3_url(root: object) -> bool:
    """True for ``s3://bucket[/prefix]`` (also as pathlib made it: ``s3:/bucket/prefix``)."""
    text = str(root)
    return text.startswith(S3_SCHEME) or text.startswith("s3:/")


def normalise_s3_url(root: object) -> str:
    """``s3://bucket/prefix`` without a trailing slash, from a string or a Path that ate a slash."""
    text = str(root)
    rest = text[len(S3_SCHEME) :] if text.startswith(S3_SCHEME) else text[len("s3:/") :]
    return S3_SCHEME + rest.strip("/")


@dataclass(frozen=True)
class ObjectInfo:
    """One listed object: its key below the store prefix, its size in bytes and its ETag."""

    key: str
    size: int
    etag: str


@dataclass(frozen=True, eq=False)
class ObjectStore:
    """The objects under ``s3://bucket/prefix/``; keys given to its methods are relative to the prefix."""

    bucket: str
    prefix: str
    endpoint_url: str | None = None
    region: str = "us-east-1"

    def __getstate__(self) -> dict[str, Any]:
        # The clients stay behind (a boto3 client does not pickle): a store sent to a Dask worker
        # or a Prefect task process opens its own on first use.
        return {k: v for k, v in self.__dict__.items() if k not in ("client", "filesystem")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @classmethod
    def from_url(cls, url: str) -> ObjectStore:
        """The bucket prefix of ``url`` with the endpoint and region of the environment."""
        rest = normalise_s3_url(url)[len(S3_SCHEME) :]
        bucket, _, prefix = rest.partition("/")
        if not bucket:
            raise ValueError(f"{url!r} names no bucket: expected s3://bucket/prefix")
        endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL") or None
        region = os.environ.get("AWS_DEFAULT_REGION") or os.environ.get("AWS_REGION") or "us-east-1"
        return cls(bucket, prefix.strip("/"), endpoint, region)

    @property
    def url(self) -> str:
        return f"{S3_SCHEME}{self.bucket}/{self.prefix}".rstrip("/")

    def full_key(self, key: str) -> str:
        return f"{self.prefix}/{key}" if self.prefix else key

    def path(self, key: str) -> str:
        """``bucket/prefix/key``: how pyarrow's filesystem names the object."""
        return f"{self.bucket}/{self.full_key(key)}"

    @cached_property
    def client(self) -> Any:
        import boto3  # the s3 extra; only a store on object storage needs it
        from botocore.config import Config

        # Retries with backoff: a loaded endpoint throttles, which must not fail a commit.
        config = Config(
            retries={"max_attempts": 4, "mode": "standard"}, connect_timeout=3, read_timeout=60, max_pool_connections=16
        )
        return boto3.client("s3", endpoint_url=self.endpoint_url, region_name=self.region, config=config)

    @cached_property
    def filesystem(self) -> pafs.S3FileSystem:
        scheme, _, host = (self.endpoint_url or "").partition("://")
        options: dict[str, Any] = {"region": self.region}
        if self.endpoint_url:
            options |= {"endpoint_override": host.rstrip("/"), "scheme": scheme}
        key, secret = os.environ.get("AWS_ACCESS_KEY_ID"), os.environ.get("AWS_SECRET_ACCESS_KEY")
        if key and secret:
            options |= {"access_key": key, "secret_key": secret, "session_token": os.environ.get("AWS_SESSION_TOKEN")}
        return pafs.S3FileSystem(**options)

    def _fail(self, action: str, key: str, error: Exception) -> ObjectStoreError:
        return ObjectStoreError(f"{action} s3://{self.bucket}/{self.full_key(key)} failed: {error}")

    def put(self, key: str, data: bytes) -> None:
        """Write ``data`` as object ``key`` (an S3 put is atomic: readers see the old or the new object)."""
        try:
            self.client.put_object(Bucket=self.bucket, Key=self.full_key(key), Body=data)
        except Exception as error:  # botocore's errors share no base class with OSError
            raise self._fail("writing", key, error) from error

    def put_file(self, key: str, path: Path) -> None:
        """Upload local file ``path`` as object ``key``, streamed (multipart above 64 MB); the object
        appears whole when the upload completes, never in part."""
        from boto3.exceptions import S3UploadFailedError
        from boto3.s3.transfer import TransferConfig
        from botocore.exceptions import BotoCoreError, ClientError

        config = TransferConfig(multipart_threshold=64 << 20, multipart_chunksize=64 << 20, max_concurrency=4)
        try:
            self.client.upload_file(str(path), self.bucket, self.full_key(key), Config=config)
        except (BotoCoreError, ClientError, S3UploadFailedError) as error:
            raise self._fail("writing", key, error) from error

    def put_if_absent(self, key: str, data: bytes) -> bool:
        """Write object ``key`` only if none exists; False (nothing written) when one does."""
        return self._put_if(key, data, ("PreconditionFailed", "ConditionalRequestConflict", "412"), IfNoneMatch="*")

    def put_if_match(self, key: str, data: bytes, etag: str) -> bool:
        """Replace object ``key`` only if it is still the one with ETag ``etag``; False (nothing written)
        when another writer replaced or deleted it since."""
        refused = ("PreconditionFailed", "ConditionalRequestConflict", "NoSuchKey", "412", "404")
        return self._put_if(key, data, refused, IfMatch=etag)

    def _put_if(self, key: str, data: bytes, refused: tuple[str, ...], **condition: str) -> bool:
        """A conditional put: False when the endpoint answers one of the ``refused`` error codes."""
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            self.client.put_object(Bucket=self.bucket, Key=self.full_key(key), Body=data, **condition)
        except ClientError as error:
            if error.response.get("Error", {}).get("Code", "") in refused:
                return False
            raise self._fail("writing", key, error) from error
        except BotoCoreError as error:  # the endpoint cannot be reached, a timeout, ...
            raise self._fail("writing", key, error) from error
        return True

    def get(self, key: str) -> bytes:
        """The bytes of object ``key``; FileNotFoundError when there is none."""
        return self._read(key, {})

    def get_range(self, key: str, offset: int, size: int) -> bytes:
        """``size`` bytes of object ``key`` from byte ``offset`` (one ranged GET); fewer at its end."""
        return self._read(key, {"Range": f"bytes={offset}-{offset + size - 1}"}) if size > 0 else b""

    def _read(self, key: str, options: dict[str, str]) -> bytes:
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            return self.client.get_object(Bucket=self.bucket, Key=self.full_key(key), **options)["Body"].read()
        except ClientError as error:
            if error.response.get("Error", {}).get("Code") in ("NoSuchKey", "404"):
                raise FileNotFoundError(f"s3://{self.bucket}/{self.full_key(key)}") from error
            raise self._fail("reading", key, error) from error
        except BotoCoreError as error:
            raise self._fail("reading", key, error) from error

    def list(self, prefix: str) -> list[ObjectInfo]:
        """Every object whose key starts with ``prefix`` (relative keys), in key order."""
        found = []
        paginator = self.client.get_paginator("list_objects_v2")
        strip = len(self.full_key(""))
        try:
            for page in paginator.paginate(Bucket=self.bucket, Prefix=self.full_key(prefix)):
                found += [ObjectInfo(o["Key"][strip:], o["Size"], o["ETag"]) for o in page.get("Contents", ())]
        except Exception as error:
            raise self._fail("listing", prefix, error) from error
        return found

    def delete(self, keys: Iterable[str]) -> None:
        """Delete objects ``keys`` (missing ones are no error), 1,000 per request."""
        batch = [{"Key": self.full_key(key)} for key in keys]
        for start in range(0, len(batch), 1000):
            try:
                self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": batch[start : start + 1000]})
            except Exception as error:
                raise self._fail("deleting", batch[start]["Key"], error) from error
