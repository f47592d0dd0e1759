"""The installed toolkit's version, as stamped into manifests, world records and dataset cards."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version


def code_version() -> str:
    """The version of the installed ``tofg`` distribution ("unknown" when run from a bare checkout)."""
    try:
        return version("tofg")
    except PackageNotFoundError:
        return "unknown"
