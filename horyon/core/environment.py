"""The installed versions a result depends on, recorded beside it (evaluation runs, synthetic datasets)."""

from __future__ import annotations

import platform
from collections.abc import Iterable
from importlib.metadata import PackageNotFoundError, version


def installed_version(name: str) -> str | None:
    """The installed version of distribution ``name`` (e.g. ``"opencv-python-headless"``), None if absent."""
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def package_versions(names: Iterable[str]) -> dict[str, str | None]:
    """``{"python": "3.11.7", name: version or None, ...}`` for the distributions ``names``."""
    return {"python": platform.python_version(), **{name: installed_version(name) for name in names}}


def changed_keys(old: dict, new: dict) -> list[str]:
    """The keys whose values differ between two such records (either side may lack a key)."""
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
