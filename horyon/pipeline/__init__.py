"""The pose pipeline (localise → crop → correspond → mask filter → lift → register) and its entry points:
:class:`PoseEstimator` and its functional form :func:`estimate_pose`, configured by a typed
:class:`PipelineConfig` (:func:`pipeline_config` builds one from shortcuts and ``key=value`` overrides)."""

from __future__ import annotations

from horyon.core.contracts import PoseEstimate, PoseMethod, ViewHint
from horyon.pipeline.config import PipelineConfig, pipeline_config
from horyon.pipeline.pipeline import PoseEstimator, auto_crop, auto_mask, estimate_pose
from horyon.pipeline.registry import (
    CORRESPONDENCES,
    DEFAULT_METHOD,
    LOCALISERS,
    register_correspondences,
    register_localiser,
)

__all__ = [
    "DEFAULT_METHOD",
    "PipelineConfig",
    "PoseEstimate",
    "PoseEstimator",
    "PoseMethod",
    "ViewHint",
    "auto_crop",
    "auto_mask",
    "available_crops",
    "available_methods",
    "estimate_pose",
    "pipeline_config",
    "register_correspondences",
    "register_localiser",
]


def available_methods() -> list[str]:
    """Correspondence method names (a method whose module is missing fails when built)."""
    return sorted(CORRESPONDENCES)


def available_crops() -> list[str]:
    """Crop (localiser) names."""
    return sorted(LOCALISERS)
