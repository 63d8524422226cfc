"""Options of the text-driven localisers, one dataclass per method (``localiser.options`` of the
pipeline config; the hint localisers ``oracle``, ``box`` and ``none`` take none)."""

from __future__ import annotations

from dataclasses import dataclass, field

from horyon.errors import HoryonInputError
from horyon.weights.gdino import DEFAULT_GDINO


@dataclass
class LabelEvidenceOptions:
    """ImageNet label evidence added to the region scorer's logits
    (:mod:`horyon.localise.label_evidence`, steps 1–5).

    Attributes:
        weight: the evidence's weight in the logits; 0 turns it off.
        temperature: of the softmax of prompt–label cosine similarities.
        crop_px: side of the masked proposal crops the classifier sees (a multiple of 32).
        context: the crop's side as a multiple of the proposal box's longer side.
        max_log_ratio: the evidence's upper clip (nats).
    """

    weight: float = 0.0
    temperature: float = 0.02
    crop_px: int = 128
    context: float = 1.2
    max_log_ratio: float = 8.0

    def __post_init__(self) -> None:
        if self.weight < 0 or self.temperature <= 0 or self.max_log_ratio <= 0:
            raise HoryonInputError("label evidence: weight must be ≥ 0, temperature and max_log_ratio > 0, got "
                                   f"{self.weight}, {self.temperature}, {self.max_log_ratio}")
        if self.crop_px < 32 or self.crop_px % 32:
            raise HoryonInputError(f"label evidence: crop_px must be a multiple of 32 (≥ 32), got {self.crop_px}")
        if self.context < 1.0:
            raise HoryonInputError(f"label evidence: context must be ≥ 1, got {self.context}")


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
        cross_view_embedding_weight: the weight of the two regions' ImageNet-classifier feature
            cosine in the same choice (0 = descriptors only).
        cross_view_size_weight: the weight of the two regions' metric-size agreement in the same
            choice (:func:`~horyon.localise.cross_view.size_agreement`: the top's height above the
            support plane and the footprint's longer side; 0 = sizes not compared).
        cross_view_candidates: the choice considers each view's this many most probable regions
            (their crops are what the classifier sees).
        pair_decision: with both views to localise, ``"pair"``: both views are found when the chosen
            pair's confidence sqrt(p_a · p_q) reaches ``pair_min_confidence``, else neither;
            ``"view"``: each view by its own best region's probability.
        pair_min_confidence: the threshold of that pair decision (None: ``min_region_confidence``).
            Chosen by the same rule as ``min_region_confidence``, applied to the pair decision
            itself: the lowest threshold that leaves no box for ≥ 75 % of absent-object pairs on
            synthetic validation and on lmo-s2 (docs/MODEL_CARD.md, "One threshold per decision").
            With one view's box given the query keeps ``min_region_confidence``.
        pose_checked_pairs: with both views to localise and the pair decision, the pipeline
            estimates the pose from up to this many region pairs (the chosen one and the next best
            by the same pair score that the pair rule also finds) and keeps the pose whose depth
            check scores highest (:meth:`horyon.pipeline.pipeline.PoseEstimator.estimate`); 1 = the
            chosen pair alone. Each pair checked costs one pose stage.
        labels: the ImageNet classifier's evidence for each proposal (``labels.weight=0``: off).
    """

    checkpoint: str | None = None
    min_confidence: float = 0.7
    relative_threshold: float = 0.5
    proposals: str = "depth"
    scorer: str | None = None
    min_region_confidence: float = 0.25
    cross_view_weight: float = 10.0
    cross_view_embedding_weight: float = 10.0
    cross_view_size_weight: float = 2.0
    cross_view_candidates: int = 4
    pair_decision: str = "pair"
    pair_min_confidence: float | None = 0.15
    pose_checked_pairs: int = 1
    labels: LabelEvidenceOptions = field(default_factory=LabelEvidenceOptions)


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
