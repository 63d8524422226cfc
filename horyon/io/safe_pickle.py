"""Pickled data files read without running code: only numpy arrays and plain containers.

A pickle names the callables that rebuild its objects, and ``pickle.load`` calls them: a crafted
file in a shared dataset folder could run anything. :func:`load_data_pickle` admits only the
globals that rebuild numpy arrays, dtypes and scalars and a few builtin containers; any other
global is refused before it is imported.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from horyon.errors import HoryonInputError

_NUMPY = {"numpy.core.multiarray", "numpy._core.multiarray", "numpy"}
ALLOWED_GLOBALS = {
    *((m, n) for m in _NUMPY for n in ("_reconstruct", "scalar", "ndarray", "dtype")),
    *((m, n) for m in ("builtins", "__builtin__") for n in ("set", "frozenset", "complex", "bytearray", "slice")),
    ("_codecs", "encode"),  # how protocol ≤ 2 stores bytes (an array's buffer): a pure str → bytes function
}


class ForbiddenGlobal(pickle.UnpicklingError):
    """The pickle names a callable outside :data:`ALLOWED_GLOBALS`."""


class DataUnpickler(pickle.Unpickler):
    """An unpickler that rebuilds only :data:`ALLOWED_GLOBALS`."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in ALLOWED_GLOBALS:
            raise ForbiddenGlobal(f"global {module}.{name} is not allowed in a data file")
        return super().find_class(module, name)


def load_data_pickle(path: str | Path, encoding: str = "latin1") -> Any:
    """The object of a pickle file that holds only numpy arrays and plain containers; a file that
    names any other callable is refused with an error naming it."""
    try:
        with open(path, "rb") as fh:
            return DataUnpickler(fh, encoding=encoding).load()
    except ForbiddenGlobal as exc:
        raise HoryonInputError(f"{path}: refused to read this pickle: {exc} (only numpy arrays and plain containers)") from exc
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError) as exc:
        raise HoryonInputError(f"{path}: not a readable data pickle: {exc}") from exc
