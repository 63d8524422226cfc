"""The dataset interface every reader implements (BOP, NOCS/REAL275, synthetic).

Units: poses model→camera as 4×4 float64 with translation in **mm** (BOP),
meshes in mm, frames' depth in metres (:class:`horyon.core.frame.RGBDFrame`).
The metrics and the evaluation runner only use this interface.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from horyon.core.mesh import Mesh
from horyon.core.frame import RGBDFrame


@dataclass(frozen=True)
class Instance:
    """One annotated object instance in one image."""

    scene_id: int
    im_id: int
    inst: int  # index in that image's ground-truth list
    obj_id: int
    T_m2c_mm: np.ndarray  # 4×4 float64, translation in mm; apply as stored (may be slightly non-orthonormal)
    bbox_visib: tuple[int, int, int, int] | None = None  # x, y, w, h (px) of the visible part
    bbox_obj: tuple[int, int, int, int] | None = None
    visib_fract: float | None = None


@dataclass(frozen=True)
class ObjectInfo:
    """``models_info.json`` entry: diameter (mm) and symmetries (BOP format, mm)."""

    obj_id: int
    diameter_mm: float
    symmetries_discrete: tuple[np.ndarray, ...] = ()  # each 4×4 float64, translation in mm
    symmetries_continuous: tuple[dict, ...] = ()  # each {"axis": [x,y,z], "offset": [x,y,z] mm}
    extra: dict = field(default_factory=dict)

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)


class PoseDataset(abc.ABC):
    """Lazy access to an RGB-D object-pose dataset. Nothing heavy loads until asked."""

    name: str
    root: Path

    @abc.abstractmethod
    def scene_ids(self) -> list[int]: ...

    @abc.abstractmethod
    def image_ids(self, scene_id: int) -> list[int]: ...

    @abc.abstractmethod
    def instances(self, scene_id: int, im_id: int) -> list[Instance]: ...

    @abc.abstractmethod
    def frame(self, scene_id: int, im_id: int) -> RGBDFrame: ...

    @abc.abstractmethod
    def mask(self, scene_id: int, im_id: int, inst: int, visible: bool = True) -> np.ndarray:
        """(H, W) bool mask of instance ``inst`` (visible part by default)."""

    @abc.abstractmethod
    def object_ids(self) -> list[int]: ...

    @abc.abstractmethod
    def object_info(self, obj_id: int) -> ObjectInfo: ...

    @abc.abstractmethod
    def model_mesh(self, obj_id: int, kind: str = "eval") -> Mesh:
        """The object's mesh in mm; ``kind`` = "eval" (for metrics) or "full" (for pictures)."""

    @abc.abstractmethod
    def prompts(self) -> "dict[int, dict[str, str]]":
        """obj_id → {"name", "standard", "generic", "no_name", "misleading"}."""
