"""The contract between the pose pipeline, its callers (CLI, evaluation) and its stages.

Stage flow: localise (full image → :class:`Localisation`) → crop (:class:`CropView`) → correspond
(:class:`CropMatches`) → mask filter → lift → register → refine (:class:`PoseEstimate`). Every stage
imports these types from here, never from the pipeline that assembles them.

Poses here are T_A→Q, 4×4 float64, translation in **metres** (depth is metres).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from horyon.core.frame import RGBDFrame
from horyon.errors import HoryonInputError

if TYPE_CHECKING:
    from horyon.geometry.crop import SquareCrop



@dataclass
class ViewHint:
    """What the caller knows about the object in one view (oracle or user-given)."""

    box_xywh: tuple[float, float, float, float] | None = None  # full-image pixels
    mask: np.ndarray | None = None  # (H, W) bool, full image


LOW_CONFIDENCE_INLIERS = 15


@dataclass
class PoseEstimate:
    """Result of one anchor/query estimate."""

    T_a2q_m: np.ndarray  # 4×4 float64 T_A→Q, translation in metres
    success: bool
    reason: str = ""
    n_matches: int = 0
    n_inliers: int = 0
    mask_anchor: np.ndarray | None = None  # predicted (H, W) bool masks, None when not predicted
    mask_query: np.ndarray | None = None
    matches_anchor_uv: np.ndarray | None = None  # (N, 2) int full-image pixel indices
    matches_query_uv: np.ndarray | None = None
    inliers: np.ndarray | None = None  # (N,) bool
    boxes: tuple | None = None  # (anchor box, query box) used for the crops, full-image xywh
    inlier_threshold_m: float | None = None  # the registration's inlier distance, metres
    refined: bool = False  # the pose was refined on the masked depth (ICP) after the registration
    timings_s: dict[str, float] = field(default_factory=dict)

    @classmethod
    def failure(cls, reason: str, **kwargs) -> "PoseEstimate":
        return cls(T_a2q_m=np.eye(4), success=False, reason=reason, **kwargs)

    @property
    def transform(self) -> np.ndarray:
        """Alias of :attr:`T_a2q_m`."""
        return self.T_a2q_m

    @property
    def low_confidence(self) -> bool:
        """A pose resting on fewer than :data:`LOW_CONFIDENCE_INLIERS` inliers: the registration's
        minimum can be met by chance (wrong intrinsics gave 7 of 7,846). Not a failure: dense matching
        yields few-percent inlier ratios on good poses too, so only the count is judged."""
        return bool(self.success and self.n_inliers < LOW_CONFIDENCE_INLIERS)


class PoseMethod(Protocol):
    """Anything that estimates T_A→Q for a prompted object."""

    name: str

    def estimate(
        self, anchor: RGBDFrame, query: RGBDFrame, prompt: str, anchor_hint: ViewHint, query_hint: ViewHint
    ) -> PoseEstimate: ...


@dataclass
class Localisation:
    """A localiser's answer: the object's box in full-image pixels, or None with the reason;
    ``candidates_xywh``: the boxes it chose among (the depth proposals), empty when it has none to show."""

    box_xywh: tuple[float, float, float, float] | None
    score: float = 1.0
    reason: str = ""
    candidates_xywh: tuple[tuple[float, float, float, float], ...] = ()


class Localiser(Protocol):
    name: str

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation: ...


@dataclass
class CropView:
    """One view after localisation and cropping."""

    frame: RGBDFrame  # the full frame (depth and K for lifting)
    crop: SquareCrop
    rgb: np.ndarray  # (S, S, 3) uint8, the resized crop
    mask: np.ndarray | None  # (S, S) bool hint mask mapped into the crop, None when unknown


@dataclass
class CropMatches:
    """Correspondences between two crops, in continuous crop coordinates."""

    uv_anchor: np.ndarray  # (N, 2) float64
    uv_query: np.ndarray  # (N, 2) float64
    scores: np.ndarray  # (N,) float, higher = better
    mask_anchor: np.ndarray | None = None  # (S, S) bool predicted by the stage, None = not predicted
    mask_query: np.ndarray | None = None
    weights: np.ndarray | None = None  # (N,) ≥ 0 weight in the registration's least-squares fits, None = equal
    sources: np.ndarray | None = None  # (N,) int: which matcher found each match (0 dense, 1 sparse), None = one
    mutual: np.ndarray | None = None  # (N,) bool: each view's point is the other's nearest neighbour, None = not known

    #: The per-match arrays: one row per match (the optional ones may be None).
    ROWS = ("uv_anchor", "uv_query", "scores", "weights", "sources", "mutual")

    def check_rows(self, stage: str) -> None:
        """Raise :class:`~horyon.errors.HoryonInputError` naming ``stage`` when a per-match array
        does not hold one row per score."""
        n = len(self.scores)
        for name in self.ROWS:
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise HoryonInputError(f"correspondences {stage!r}: {name} has {len(value)} rows for {n} matches")

    def select(self, keep: np.ndarray) -> CropMatches:
        """The matches at ``keep`` ((N,) bool or indices), every per-match array alike; the masks stay."""
        return dataclasses.replace(self, **{name: select_rows(getattr(self, name), keep) for name in self.ROWS})


def select_rows(values: np.ndarray | None, keep: np.ndarray, dtype: type | None = None) -> np.ndarray | None:
    """``values[keep]`` as an array (of ``dtype`` when given); None, an optional array left out, stays None."""
    return None if values is None else np.asarray(values, dtype=dtype)[keep]


class Correspondences(Protocol):
    """Describe + match: SIFT†, XFeat†, or the Horyon model's dense features."""

    name: str
    predicts_masks: bool

    def __call__(self, anchor: CropView, query: CropView, prompt: str) -> CropMatches: ...
