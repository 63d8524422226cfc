"""The refinements already run on one pair, by starting pose (the pipeline's ``refine.reuse_within``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from horyon.registration.kabsch import probe_points


class RefinedStarts:
    """The refinements already run on one pair, by starting pose: a start that moves the probes of
    ``points_m`` (anchor object points, metres; :func:`~horyon.registration.kabsch.probe_points`) by
    less than ``within_m`` on average from a known one reuses its result, the nearest one
    (the pipeline's ``refine.reuse_within``; :func:`horyon.registration.icp._last_stage` does the same inside the ICP).
    ``result`` is whatever the caller keeps of a refinement."""

    def __init__(self, points_m: np.ndarray | None, within_m: float) -> None:
        self.probes = None if points_m is None else probe_points(points_m)
        self.within_m = within_m
        self.starts: list[np.ndarray] = []
        self.results: list[Any] = []

    def _moved(self, T: np.ndarray) -> np.ndarray:
        return self.probes @ T[:3, :3].T + T[:3, 3]

    def find(self, T: np.ndarray) -> Any | None:
        if self.probes is None or not self.within_m > 0 or not self.starts or len(self.probes) == 0:
            return None
        shift = np.linalg.norm(np.stack(self.starts) - self._moved(T), axis=-1).mean(1)
        i = int(np.argmin(shift))
        return self.results[i] if shift[i] < self.within_m else None

    def add(self, T: np.ndarray, result: Any) -> None:
        if self.probes is not None:
            self.starts.append(self._moved(T))
            self.results.append(result)
