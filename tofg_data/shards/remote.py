"""Where a shard set lives and how its files are read from a server: ``Location`` (a local folder or
an fsspec URL), network deadlines and timeouts, bounded reads, the errors that say why a request
failed, and the redaction that keeps credentials out of everything stored or shown. The manifest,
the shard set and ``verify`` read through these; the byte layout they read is README.md's."""

from __future__ import annotations

import math
import os
import re
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import fsspec

from tofg_data.shards.format import ShardFormatError

_READ_CHUNK = 8 << 20
# every request has a deadline, which a download extends by its size at NETWORK_MIN_RATE (a trickle of
# bytes keeps each read alive; only the deadline ends it), and over HTTP(S) every read and connection a
# timeout (a server that stops sending ends a read there). The environment variables set them in seconds.
NETWORK_READ_TIMEOUT_S = 30.0
NETWORK_DEADLINE_S = 60.0
NETWORK_MIN_RATE = 1 << 20  # bytes per second
READ_TIMEOUT_ENV, DEADLINE_ENV = "TOFG_NETWORK_READ_TIMEOUT_S", "TOFG_NETWORK_DEADLINE_S"
# query-string parameters that carry credentials (presigned S3 and GCS URLs, Azure SAS signatures, API
# keys and tokens); matched without case, and any name ending in one of the suffixes
_SECRET_PARAMS = {"x-amz-signature", "x-amz-credential", "x-amz-security-token", "x-goog-signature",
                  "x-goog-credential", "signature", "sig", "token", "access_token", "api_key", "apikey", "key",
                  "password", "secret", "auth"}
_SECRET_SUFFIXES = ("token", "signature", "secret", "password", "credential", "_key", "-key")
_URL = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://[^\s'\"<>]+")


def redact_url(url: str) -> str:
    """``url`` as it may be stored or shown: user and password replaced by ``***``, and so the value
    of every query parameter that carries a credential (``X-Amz-Signature``, ``token``, ``sig``...)."""
    try:
        parts = urllib.parse.urlsplit(url)
    except ValueError:  # not parseable as a URL: shown as nothing rather than as a secret
        return "<unparseable URL>"
    netloc = parts.netloc
    if "@" in netloc:
        netloc = "***@" + netloc.rsplit("@", 1)[1]
    query = "&".join(
        f"{name}=***" if _secret(urllib.parse.unquote_plus(name)) else (f"{name}={value}" if sep else name)
        for name, sep, value in (item.partition("=") for item in parts.query.split("&") if item))
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def _secret(name: str) -> bool:
    name = name.lower()
    return name in _SECRET_PARAMS or name.endswith(_SECRET_SUFFIXES)


def redact_text(text: str) -> str:
    """``text`` with every URL in it redacted (``redact_url``): for messages that quote a URL."""
    return _URL.sub(lambda m: redact_url(m.group(0)), text)


def network_limits() -> tuple[float, float]:
    """(timeout of one read, deadline of one request) in seconds: ``$TOFG_NETWORK_READ_TIMEOUT_S``
    and ``$TOFG_NETWORK_DEADLINE_S`` if set, else ``NETWORK_READ_TIMEOUT_S`` and ``NETWORK_DEADLINE_S``;
    a ``ValueError`` naming the variable unless each is a number > 0."""
    limits = []
    for name, default in ((READ_TIMEOUT_ENV, NETWORK_READ_TIMEOUT_S), (DEADLINE_ENV, NETWORK_DEADLINE_S)):
        text = os.environ.get(name)
        try:
            value = default if text is None else float(text)
        except ValueError:
            value = math.nan
        if not (0 < value < math.inf):
            raise ValueError(f"${name} is {text!r}; it must be a number of seconds > 0")
        limits.append(value)
    return limits[0], limits[1]


class NetworkTimeout(TimeoutError):
    """A request that did not finish within its deadline."""


class _Deadline:
    """A remote stream whose reads stop once ``seconds`` have passed since it was opened (each read
    is itself bounded by the backend's read timeout, so no read outlasts the deadline by more)."""

    def __init__(self, stream: IO[bytes], seconds: float, where: str) -> None:
        self._stream, self._seconds, self._where = stream, seconds, where
        self._end = time.monotonic() + seconds

    def read(self, size: int = -1) -> bytes:
        if time.monotonic() > self._end:
            raise NetworkTimeout(f"{self._where}: the server did not send it within {self._seconds:g} s "
                                 f"(${DEADLINE_ENV} plus 1 s per MiB expected)")
        return self._stream.read(size)

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> _Deadline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Location:
    """Where a shard set lives: a local folder (``root``), or a folder URL that fsspec reads
    (``url``: http(s)://, s3://, gs://, ...). ``file://`` URLs are local folders. ``text`` is what
    is stored and shown: the folder, or the URL without its credentials (``redact_url``); only
    ``url`` holds them, and it is used only to open files."""

    text: str
    root: Path | None
    url: str | None

    @classmethod
    def parse(cls, location: str | Path) -> Location:
        """Classify ``location``: a Path or a string without '://' is a local folder."""
        if isinstance(location, Path) or "://" not in location:
            root = Path(location).expanduser().resolve()
            return cls(str(root), root, None)
        scheme, netloc, path = urllib.parse.urlsplit(location)[:3]
        if scheme == "file":
            if netloc not in ("", "localhost"):
                raise ValueError(f"{location}: file:// URLs must name a local path")
            return cls.parse(Path(urllib.parse.unquote(path)))
        url = location.rstrip("/")
        return cls(redact_url(url), None, url)

    def name(self, relative: str) -> str:
        """Path or URL (without credentials) of a file inside the set, for messages and records."""
        return str(self.root / relative) if self.root is not None else f"{self.text}/{relative}"

    def open_remote(self, relative: str, expected_bytes: int = 0) -> IO[bytes]:
        """A sequential binary stream of a file inside a remote set, each read of which times out
        (``network_limits``) and which stops at the request's deadline, extended for a download of
        ``expected_bytes``; a failure to open it is an ``OSError`` that says why (``remote_error``)."""
        where = self.name(relative)
        read_timeout, deadline = network_limits()
        deadline += expected_bytes / NETWORK_MIN_RATE
        url = f"{self.url}/{relative}"
        http = urllib.parse.urlsplit(url).scheme in ("http", "https")
        try:
            import aiohttp  # fsspec's HTTP backend; imported here, as only a remote set needs it

            options = {"client_kwargs": {"timeout": aiohttp.ClientTimeout(
                total=None, sock_connect=read_timeout, sock_read=read_timeout)}} if http else {}
            fs, path = fsspec.core.url_to_fs(url, **options)
            # fsspec's random-access HTTP file needs Range support; a plain stream works with any server
            stream = fs.open(path, "rb", **({"block_size": 0} if http else {}))
        except Exception as exc:  # each fsspec backend raises its own kinds
            raise remote_error(where, exc) from None
        return _Deadline(stream, deadline, where)


def remote_error(url: str, error: BaseException) -> OSError:
    """A failure of fsspec at ``url`` as an ``OSError`` whose message says why: the HTTP status
    and reason, or the innermost cause (fsspec's own FileNotFoundError holds only the URL). A 404
    stays a ``FileNotFoundError``."""
    chain = [error]
    while (cause := chain[-1].__cause__ or chain[-1].__context__) is not None and len(chain) < 16:
        chain.append(cause)
    url = redact_text(url)  # the backends' own texts may quote the URL with its credentials
    if any(type(e).__name__ == "TooManyRedirects" for e in chain):  # aiohttp's, whose "status" is 0
        return OSError(f"{url}: too many redirects (the server redirects in a loop)")
    status = next((e for e in chain if isinstance(getattr(e, "status", None), int) and e.status > 0), None)
    if status is not None:
        kind = FileNotFoundError if status.status == 404 else OSError
        reason = redact_text(str(getattr(status, "message", "") or "no reason given"))
        return kind(f"{url}: HTTP {status.status} ({reason})")
    innermost = chain[-1]
    said = redact_text(str(innermost))
    kind = type(innermost).__name__
    return OSError(f"{url}: {kind}: {said}" if said != url else f"{url}: {kind}")


def read_bounded(stream: IO[bytes], limit: int, *, where: str, chunk_bytes: int = _READ_CHUNK) -> bytes:
    """All of ``stream``, refusing (``ShardFormatError``) more than ``limit`` bytes, read
    ``chunk_bytes`` at a time (a read allocates its whole request first)."""
    parts, n = [], 0
    while chunk := stream.read(min(chunk_bytes, limit + 1 - n)):
        n += len(chunk)
        if n > limit:
            raise ShardFormatError(where, f"more than {limit} bytes")
        parts.append(chunk)
    return b"".join(parts)


def read_remote(stream: IO[bytes], limit: int, *, where: str) -> bytes:
    """``read_bounded`` of a remote stream, whose failures are ``remote_error``s."""
    try:
        return read_bounded(stream, limit, where=where)
    except (ShardFormatError, NetworkTimeout):
        raise
    except Exception as exc:  # a connection that breaks midway raises the backend's own kinds
        raise remote_error(where, exc) from None
