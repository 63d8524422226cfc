"""One run per output folder: an exclusive lock on ``OUTDIR/.horyon.lock`` held while a run writes there.

``flock`` locks belong to the open file and vanish with the process, so a killed run never leaves a
stale lock behind; a second run (another process, or the same one) on the same folder fails at once
with the holder's pid instead of interleaving its rows with the first one's.
"""

from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from horyon.errors import HoryonInputError

LOCK_NAME = ".horyon.lock"


@contextmanager
def run_folder_lock(out: Path, what: str = "--out") -> Iterator[None]:
    """Hold the run lock of folder ``out`` (created when missing) for the ``with`` block.

    A folder this call created is removed again when the run wrote nothing into it (e.g. it was
    refused for bad input); otherwise the lock file stays, empty of meaning once no process holds it.
    """
    if out.exists() and not out.is_dir():
        raise HoryonInputError(f"{what} {out} exists and is not a folder")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise HoryonInputError(
                f"{what} {out} is in use by another run (pid {holder}); wait for it, or choose another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock
        if created and [p.name for p in out.iterdir()] == [LOCK_NAME]:
            (out / LOCK_NAME).unlink()
            out.rmdir()
