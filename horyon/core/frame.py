"""Scene types: camera intrinsics and RGB-D frames, with validated loaders.

Pixel convention (the one BOP's renderer and ours use): pixel index ``(u, v)``
covers the continuous image square ``[u, u+1) × [v, v+1)``, its centre is at
``(u + 0.5, v + 0.5)``, and ``K`` maps camera points to continuous coordinates.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from horyon.errors import HoryonInputError


def _read_camera_json(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"intrinsics file not found: {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise HoryonInputError(f"intrinsics file {path} is not UTF-8 text: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise HoryonInputError(f"intrinsics file {path} is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise HoryonInputError(f"intrinsics file {path}: expected a JSON object, got {type(data).__name__}")
    return data


def _number(value, key: str, path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise HoryonInputError(f"intrinsics file {path}: {key!r} must be a number, got {value!r}")
    return float(value)


def depth_scale_in_json(path: str | Path) -> float | None:
    """``depth_scale`` (mm per depth unit, BOP's camera.json) of a camera file, None when it has none."""
    data = _read_camera_json(path)
    if "depth_scale" not in data:
        return None
    scale = _number(data["depth_scale"], "depth_scale", path)
    if not scale > 0:
        raise HoryonInputError(f"intrinsics file {path}: 'depth_scale' must be > 0, got {scale:g}")
    return scale


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, and the image size they belong to."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise HoryonInputError(f"intrinsics must be finite, got fx={self.fx} fy={self.fy} cx={self.cx} cy={self.cy}")
        if self.fx <= 0 or self.fy <= 0:
            raise HoryonInputError(f"intrinsics: focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise HoryonInputError(f"intrinsics: image size must be positive, got {self.width}x{self.height}")

    @property
    def K(self) -> np.ndarray:
        """3×3 float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> "Intrinsics":
        """From a 3×3 camera matrix (zero skew)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise HoryonInputError(f"K must be 3x3, got shape {K.shape}")
        if abs(K[0, 1]) > 1e-9 or np.any(np.abs(K[2] - [0, 0, 1]) > 1e-9):
            raise HoryonInputError(f"K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @classmethod
    def from_bop_cam_K(cls, cam_K: list[float], width: int, height: int) -> "Intrinsics":
        """From BOP's row-major 9-vector ``cam_K``."""
        arr = np.asarray(cam_K, dtype=np.float64)
        if arr.size != 9:
            raise HoryonInputError(f"cam_K must have 9 values, got {arr.size}")
        return cls.from_matrix(arr.reshape(3, 3), width, height)

    def check_plausible(self, where: str = "intrinsics") -> "Intrinsics":
        """Refuse a camera no RGB-D sensor has: a focal length outside 0.1–30 × the image width
        (e.g. the lens's focal length in mm instead of pixels), or a principal point more than a
        quarter of the image outside it. Returns ``self``."""
        if not 0.1 * self.width <= self.fx <= 30.0 * self.width or not 0.1 * self.width <= self.fy <= 30.0 * self.width:
            raise HoryonInputError(
                f"{where}: fx={self.fx:g}, fy={self.fy:g} px are implausible for a {self.width}x{self.height} image "
                f"(expected {0.1 * self.width:g}–{30 * self.width:g} px; a focal length in mm, not pixels?)"
            )
        if not (-0.25 * self.width <= self.cx <= 1.25 * self.width and -0.25 * self.height <= self.cy <= 1.25 * self.height):
            raise HoryonInputError(
                f"{where}: principal point cx={self.cx:g}, cy={self.cy:g} lies far outside the {self.width}x{self.height} image"
            )
        return self

    @classmethod
    def from_json(cls, path: str | Path, width: int | None = None, height: int | None = None) -> "Intrinsics":
        """Read a JSON object holding either ``cam_K`` (BOP) or ``fx, fy, cx, cy``, and check that the
        camera is plausible (:meth:`check_plausible`).

        ``width``/``height`` come from the file when present, else from the arguments.
        """
        data = _read_camera_json(path)
        w = data.get("width", width)
        h = data.get("height", height)
        if w is None or h is None:
            raise HoryonInputError(f"intrinsics file {path}: no width/height in the file and none given")
        w, h = _number(w, "width", path), _number(h, "height", path)
        if "cam_K" in data:
            cam_K = data["cam_K"]
            if not isinstance(cam_K, list) or len(cam_K) != 9:
                raise HoryonInputError(f"intrinsics file {path}: 'cam_K' must be a list of 9 numbers, got {cam_K!r}")
            K = cls.from_bop_cam_K([_number(v, "cam_K", path) for v in cam_K], int(w), int(h))
            return K.check_plausible(f"intrinsics file {path}")
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise HoryonInputError(f"intrinsics file {path}: expected 'cam_K' or fx/fy/cx/cy, missing {missing}")
        fx, fy, cx, cy = (_number(data[k], k, path) for k in ("fx", "fy", "cx", "cy"))
        return cls(fx, fy, cx, cy, int(w), int(h)).check_plausible(f"intrinsics file {path}")

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}


@dataclass
class RGBDFrame:
    """One RGB-D view: ``rgb`` uint8 (H, W, 3), ``depth_m`` float32 (H, W) metres (0 = invalid)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: Intrinsics
    name: str = "frame"

    def __post_init__(self) -> None:
        validate_rgb(self.rgb, f"{self.name}.rgb")
        validate_depth_m(self.depth_m, f"{self.name}.depth_m")
        if self.rgb.shape[:2] != self.depth_m.shape:
            raise HoryonInputError(
                f"{self.name}: rgb is {self.rgb.shape[1]}x{self.rgb.shape[0]} but depth is "
                f"{self.depth_m.shape[1]}x{self.depth_m.shape[0]} (width x height); they must match"
            )
        h, w = self.depth_m.shape
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise HoryonInputError(
                f"{self.name}: intrinsics are for {self.intrinsics.width}x{self.intrinsics.height} "
                f"but the image is {w}x{h}"
            )

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])

    @classmethod
    def from_files(
        cls,
        rgb_path: str | Path,
        depth_path: str | Path,
        intrinsics: Intrinsics,
        depth_scale_mm: float = 1.0,
        name: str | None = None,
    ) -> "RGBDFrame":
        """Load an RGB image and a 16-bit depth PNG; depth_m = raw · depth_scale_mm / 1000 (BOP convention)."""
        from horyon.io.images import read_depth_m, read_rgb

        rgb = read_rgb(rgb_path)
        depth = read_depth_m(depth_path, depth_scale_mm)
        return cls(rgb, depth, intrinsics, name=name or Path(rgb_path).stem)


def validate_rgb(rgb: np.ndarray, what: str) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
        shape = getattr(rgb, "shape", None)
        raise HoryonInputError(f"{what}: expected an (H, W, 3) uint8 array, got shape {shape}")
    if rgb.dtype != np.uint8:
        raise HoryonInputError(f"{what}: expected dtype uint8, got {rgb.dtype}")


def validate_depth_m(depth_m: np.ndarray, what: str) -> None:
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2:
        raise HoryonInputError(f"{what}: expected an (H, W) float32 array in metres, got shape {getattr(depth_m, 'shape', None)}")
    if depth_m.dtype != np.float32:
        raise HoryonInputError(f"{what}: expected dtype float32 (metres), got {depth_m.dtype}")
    if not np.all(np.isfinite(depth_m)):
        raise HoryonInputError(f"{what}: depth has NaN/inf values; use 0 for invalid pixels")
    if np.any(depth_m < 0):
        raise HoryonInputError(f"{what}: depth has negative values")
    valid = depth_m[depth_m > 0]
    if valid.size and float(np.median(valid)) > 100.0:
        raise HoryonInputError(
            f"{what}: median depth {float(np.median(valid)):.1f} looks like millimetres; depth_m must be metres "
            "(check the depth scale)"
        )
