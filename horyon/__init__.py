"""horyon: open-vocabulary relative object 6D pose estimation.

Pipeline stages live in their own sub-packages, in the order data flows:
``localise`` → ``correspond`` (the stage adapters: ``model`` encode / fuse / decode, or the sparse
baselines; plain matchers in ``match``) → ``registration`` → ``evaluate``. ``core`` holds the
contracts between them, ``pipeline`` assembles them, ``weights`` says where weights come from.
"""

from __future__ import annotations

from horyon.errors import HoryonInputError
from horyon.core.frame import Intrinsics, RGBDFrame

__version__ = "0.1.0"

_LAZY = ("estimate_pose", "PoseEstimator", "PipelineConfig", "pipeline_config")
__all__ = ["HoryonInputError", "Intrinsics", "RGBDFrame", "__version__", *_LAZY]


def __getattr__(name: str):  # lazy: keep `import horyon` light
    if name in _LAZY:
        import horyon.pipeline

        return getattr(horyon.pipeline, name)
    raise AttributeError(f"module 'horyon' has no attribute {name!r}")
