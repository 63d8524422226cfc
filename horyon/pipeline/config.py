"""The typed configuration of the pose pipeline, from the command line to each stage.

``PipelineConfig`` is a tree of dataclasses; every leaf can be set by a dotted key
(``--set registration.max_seeds=32``, :func:`horyon.core.config.apply_overrides`), and the tree is
what a run's ``config.json`` records. A ``method`` + ``options`` node takes the options dataclass
of its method from :mod:`horyon.pipeline.registry`, and its options' keys directly.

=====================  ==========================================================================
key                    meaning
=====================  ==========================================================================
``localiser.method``   crop mode: ``auto``, ``oracle``, ``box``, ``none``, ``self``, ``gdino``
``localiser.*``        that localiser's options (``checkpoint``, ``min_confidence``, ...)
``correspondences.*``  ``method`` (``sift``, ``xfeat``, ``horyon``) and its options
``mask``               ``auto``, ``oracle``, ``predicted`` or ``none``
``crop.*``             ``size_px`` (None: the stage's native size), ``margin``, ``border``
``registration.*``     ``method``, ``inlier_threshold_m``, ``min_inliers``, ``seed``, its options
``refine.*``           ``method`` (``icp``, ``none``), which poses are compared (``per_source``,
                       ``mutual_subsets``, ``runner_ups``) and how (``free_space``, ``match_support``), its options (``voxel_m``, ...)
``min_matches``        fewer lifted matches than this is a failure ("too few matches")
``device``             torch device of every network stage
``parallel``           with several torch threads, a pair's registrations (one torch thread each) and ICP
                       refinements run side by side: the same results, less time (docs/REGISTRATION.md)
=====================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from horyon.core.config import MethodOptions, apply_overrides, to_dict
from horyon.errors import HoryonInputError
from horyon.pipeline.registry import (
    AUTO,
    DEFAULT_METHOD,
    MASK_MODES,
    correspondences_options_type,
    localiser_options_type,
    refine_options_type,
    registration_options_type,
)

CROP_BORDERS = ("pad", "shift")
RUNNER_UPS = ("union", "minority", "all")
#: Side of the square crop when neither the config nor the correspondence stage names one (pixels).
DEFAULT_CROP_SIZE_PX = 256


@dataclass
class LocaliseConfig(MethodOptions):
    """Where the object is in each full image: ``method`` is the crop mode, ``options`` its options."""

    method: str = AUTO
    options: Any = None

    @staticmethod
    def options_type(method: str) -> type | None:
        return localiser_options_type(method)


@dataclass
class CorrespondConfig(MethodOptions):
    """Describe + match on the two crops: ``method`` and its options dataclass."""

    method: str = DEFAULT_METHOD
    options: Any = None

    @staticmethod
    def options_type(method: str) -> type | None:
        return correspondences_options_type(method)


@dataclass
class CropConfig:
    """The square crop around the localised box.

    Attributes:
        size_px: side S the correspond stage sees (pixels); None = the stage's native size (its
            ``crop_size_px`` / ``crop_size``), else :data:`DEFAULT_CROP_SIZE_PX`.
        margin: square side = max(w, h) · margin around the box centre.
        border: "pad" (keep centred, zero-pad) or "shift" (slide inside the image).
    """

    size_px: int | None = None
    margin: float = 1.1
    border: str = "pad"


@dataclass
class RegistrationConfig(MethodOptions):
    """Robust rigid registration of the lifted matches (:func:`horyon.registration.register`).

    Attributes:
        method: "sc2", "cliques", "ransac" or "kabsch".
        inlier_threshold_m: inlier distance in metres (when ``threshold_fraction`` is None).
        threshold_fraction: when set, the inlier distance is this fraction of the object's 3D extent
            (:func:`~horyon.pipeline.lift.object_extent_m` of the anchor's lifted matches), so that it
            scales with the scene: depth in the wrong unit no longer makes every match an inlier.
        threshold_cap_fraction: when set (default 0.1), the inlier distance is at most this fraction
            of that extent. It only ever shrinks the threshold, for small objects and for scenes whose
            depth came in too small a unit (centimetres or metres read as millimetres), where an
            absolute 10 mm would make nearly every match an inlier. ``null`` turns it off.
        min_inliers: fewest inliers for success (None: the method's default).
        seed: seed of the random choices.
        options: the method's options dataclass.
    """

    method: str = "sc2"
    inlier_threshold_m: float = 0.01
    threshold_fraction: float | None = None
    threshold_cap_fraction: float | None = 0.1
    min_inliers: int | None = None
    seed: int = 0
    options: Any = None

    @staticmethod
    def options_type(method: str) -> type | None:
        return registration_options_type(method)


@dataclass
class RefineConfig(MethodOptions):
    """Refinement of the registered pose on the object's masked depth in both views
    (:func:`horyon.registration.icp.refine_icp`). The masks are those the matches were filtered
    with (oracle or predicted), else the ones the method predicted (Horyon-lite with mask mode
    ``none``); a method without masks (SIFT†, XFeat† with mask ``none``) leaves the pose unrefined.

    Attributes:
        method: "icp" (point-to-plane ICP from the registration's inlier threshold) or "none".
        per_source: when the matches come from several matchers (Horyon-lite's dense matches and
            the XFeat† ones added to them), also register each matcher's matches on their own, refine
            every pose and keep the one that fits the object's depth best (the union wins ties).
            Without refinement only the union is registered and its best hypothesis kept.
        runner_ups: whose distinct runner-up hypotheses (``registration.hypotheses``, SC² only) are
            refined and compared the same way: "union" (the union registration's), "minority" (also
            those of each matcher holding less than half of the matches: Horyon-lite's XFeat† matches)
            or "all" (every registration's; with ``match_support`` it scores best, docs/REGISTRATION.md).
        mutual_subsets: with ``per_source``, also register each matcher's mutual nearest
            neighbours on their own where only some of its matches are (Horyon-lite's dense
            matches; :func:`~horyon.pipeline.lift.match_subsets`), and refine and compare those
            poses the same way: hypotheses that the full match set, four fifths one-sided pairs,
            does not rank first (docs/REGISTRATION.md, "Mutual nearest neighbours registered alone").
        free_space: compare the refined poses by ICP fitness minus their free-space violations:
            the share of each view's object points that the pose puts in front of the other view's
            measured depth by more than the inlier threshold, both directions
            (:mod:`horyon.registration.free_space`). False: fitness alone.
        match_support: weight of a hypothesis's match support added to that score: the share of
            the matches it was registered from that are its inliers (before the refinement). The
            depth cannot tell a box turned onto a like face from the right pose; the matches can,
            the sparse ones most (30–60 % inliers, the dense ones 2–10 %). 0: the score is geometric.
        reuse_within: a hypothesis whose starting pose moves the anchor's object points by less
            than this fraction of the inlier threshold (mean distance) from one already refined
            takes that one's refined pose and depth score, and adds its own match support. 0 (the
            default): every hypothesis is refined. At 0.1 a third of Horyon-lite's refinements are
            saved (refine stage 0.14 → 0.11 s per pair) for −0.16 ± 0.12 AR on lmo-s2 and
            −0.04 ± 0.07 on synthetic validation (docs/REGISTRATION.md, "Reusing a refinement").
        options: the method's options dataclass (:class:`~horyon.registration.icp.IcpOptions`).
    """

    method: str = "icp"
    per_source: bool = True
    mutual_subsets: bool = True
    runner_ups: str = "all"
    free_space: bool = True
    match_support: float = 0.5
    reuse_within: float = 0.0
    options: Any = None

    @staticmethod
    def options_type(method: str) -> type | None:
        return refine_options_type(method)


@dataclass
class PipelineConfig:
    """Which stage runs, with which options (see the module doc for the keys)."""

    localiser: LocaliseConfig = field(default_factory=LocaliseConfig)
    correspondences: CorrespondConfig = field(default_factory=CorrespondConfig)
    mask: str = AUTO
    crop: CropConfig = field(default_factory=CropConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    min_matches: int = 5
    device: str = "cpu"
    parallel: bool = True  # module doc; meanwhile torch's thread count, a process-wide setting, is 1

    def __post_init__(self) -> None:
        if self.mask not in (AUTO, *MASK_MODES):
            raise HoryonInputError(f"mask: expected one of {[AUTO, *MASK_MODES]}, got {self.mask!r}")
        if self.refine.runner_ups not in RUNNER_UPS:
            raise HoryonInputError(f"refine.runner_ups: expected one of {list(RUNNER_UPS)}, got {self.refine.runner_ups!r}")
        support = self.refine.match_support
        if not (isinstance(support, (int, float)) and 0.0 <= support < float("inf")):
            raise HoryonInputError(f"refine.match_support: expected a weight ≥ 0, got {support!r}")
        reuse = self.refine.reuse_within
        if not (isinstance(reuse, (int, float)) and 0.0 <= reuse <= 1.0):
            raise HoryonInputError(f"refine.reuse_within: expected a fraction of the inlier threshold in [0, 1], got {reuse!r}")
        if self.crop.border not in CROP_BORDERS:
            raise HoryonInputError(f"crop.border: expected one of {list(CROP_BORDERS)}, got {self.crop.border!r}")
        for key in ("threshold_fraction", "threshold_cap_fraction"):
            fraction = getattr(self.registration, key)
            if fraction is not None and not 0.0 < fraction < 1.0:
                raise HoryonInputError(f"registration.{key}: expected a fraction in (0, 1), got {fraction}")
        if self.crop.size_px is not None and not 32 <= self.crop.size_px <= 2048:
            raise HoryonInputError(f"crop.size_px: expected 32–2048 pixels (the paper uses 384), got {self.crop.size_px}")

    def to_dict(self) -> dict:
        return to_dict(self)

    @property
    def method(self) -> str:
        """The correspondence method's name (the method a result is labelled with)."""
        return self.correspondences.method


def pipeline_config(
    method: str | None = None,
    crop: str | None = None,
    mask: str | None = None,
    overrides: list[str] | dict | None = None,
    device: str | None = None,
    base: PipelineConfig | None = None,
) -> PipelineConfig:
    """A :class:`PipelineConfig` from the usual shortcuts (method, crop mode, mask mode, device) and
    dotted ``key=value`` overrides, applied in that order; every value is type-checked."""
    shortcuts: dict[str, Any] = {}
    if method is not None:
        shortcuts["correspondences.method"] = method
    if crop is not None:
        shortcuts["localiser.method"] = crop
    if mask is not None:
        shortcuts["mask"] = mask
    if device is not None:
        shortcuts["device"] = device
    config = apply_overrides(base or PipelineConfig(), shortcuts, "config")
    return apply_overrides(config, overrides, "--set")
