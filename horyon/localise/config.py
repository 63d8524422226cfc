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
        proposals: ``"depth"``: where the view's depth shows objects on a support plane, the region
            scorer picks among those depth proposals, and the heat map is the fallback; ``"none"``:
            the heat map alone.
        scorer: a region-scorer checkpoint; None = the packaged one.
        min_region_confidence: the region scorer's probability below which the object counts as
            not found.
        cross_view_weight: with both views to localise, or one view's box given, the weight of
            the two regions' appearance similarity in choosing them together
            (:mod:`horyon.localise.cross_view`); 0 = each view alone.
    """

    checkpoint: str | None = None
    min_confidence: float = 0.7
    relative_threshold: float = 0.5
    proposals: str = "depth"
    scorer: str | None = None
    min_region_confidence: float = 0.2
    cross_view_weight: float = 10.0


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
