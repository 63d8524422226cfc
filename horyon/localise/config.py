"""Options of the text-driven localisers, one dataclass per method (``localiser.options`` of the
pipeline config; the hint localisers ``oracle``, ``box`` and ``none`` take none)."""

from __future__ import annotations

from dataclasses import dataclass

from horyon.weights.gdino import DEFAULT_GDINO


@dataclass
class SelfLocaliserConfig:
    """``--crop self``.

    Attributes:
        checkpoint: a localiser checkpoint (or a Horyon head checkpoint, whose coarse mask then
            localises); None = the packaged localiser.
        min_confidence: heat-map peak probability below which the object counts as not found.
        relative_threshold: the box is the component of cells ≥ this × peak around the peak.
    """

    checkpoint: str | None = None
    min_confidence: float = 0.7
    relative_threshold: float = 0.5


@dataclass
class GdinoConfig:
    """``--crop gdino``.

    Attributes:
        detector: a local GroundingDINO folder or a hub id (loaded once per process).
        box_threshold: GroundingDINO's box score threshold.
        text_threshold: its token score threshold.
    """

    detector: str = DEFAULT_GDINO
    box_threshold: float = 0.35
    text_threshold: float = 0.25
