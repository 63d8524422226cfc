"""The method's square crop: box → square around its centre → margin → resize to S×S (no distortion).

All maps are exact affine maps between continuous image coordinates
(pixel index ``i`` has its centre at ``i + 0.5``, see :mod:`horyon.core.frame`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from horyon.errors import HoryonInputError
from horyon.core.frame import Intrinsics


@dataclass(frozen=True)
class SquareCrop:
    """A square window ``[x0, x0+side) × [y0, y0+side)`` of the full image, resized to ``size × size``.

    ``x0, y0, side`` are in full-image pixels (continuous); the window may extend past the
    image border, where the crop is zero-padded.
    """

    x0: float
    y0: float
    side: float
    size: int

    @property
    def scale(self) -> float:
        """Crop pixels per full-image pixel."""
        return self.size / self.side

    def full_to_crop(self, uv_full: np.ndarray) -> np.ndarray:
        """(N, 2) continuous full-image coordinates → continuous crop coordinates."""
        uv = np.asarray(uv_full, dtype=np.float64)
        return (uv - [self.x0, self.y0]) * self.scale

    def crop_to_full(self, uv_crop: np.ndarray) -> np.ndarray:
        """(N, 2) continuous crop coordinates → continuous full-image coordinates."""
        uv = np.asarray(uv_crop, dtype=np.float64)
        return uv / self.scale + [self.x0, self.y0]

    def crop_pixels_to_full_pixels(self, idx_crop: np.ndarray) -> np.ndarray:
        """(N, 2) integer crop pixel indices → integer full-image pixel indices holding their centres."""
        idx = np.asarray(idx_crop, dtype=np.float64)
        return np.floor(self.crop_to_full(idx + 0.5)).astype(np.int64)

    def full_pixels_to_crop_pixels(self, idx_full: np.ndarray) -> np.ndarray:
        """(N, 2) integer full-image pixel indices → integer crop pixel indices holding their centres."""
        idx = np.asarray(idx_full, dtype=np.float64)
        return np.floor(self.full_to_crop(idx + 0.5)).astype(np.int64)

    def affine_full_to_crop(self) -> np.ndarray:
        """2×3 matrix mapping OpenCV pixel-centre coordinates of the full image to those of the crop."""
        s = self.scale
        # crop_c = s·(full_c + 0.5 − x0) − 0.5
        return np.array(
            [[s, 0.0, s * (0.5 - self.x0) - 0.5], [0.0, s, s * (0.5 - self.y0) - 0.5]], dtype=np.float64
        )

    def apply(self, image: np.ndarray, interpolation: str = "linear") -> np.ndarray:
        """Resample ``image`` (H, W[, C]) into the crop; outside the image is 0.

        Use ``"nearest"`` for depth and masks (never mix depths across edges), ``"linear"``
        or ``"area"`` for colour.
        """
        flags = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST, "area": cv2.INTER_AREA}
        if interpolation not in flags:
            raise HoryonInputError(f"interpolation must be one of {sorted(flags)}, got {interpolation!r}")
        src = image
        if src.dtype == bool:
            src = src.astype(np.uint8)
        matrix = self.affine_full_to_crop()
        flag = flags[interpolation]
        if flag == cv2.INTER_AREA:
            # warpAffine has no area filter: shrink with resize(INTER_AREA) first (continuous
            # coordinates scale by exactly w2/w, h2/h), then warp the small image linearly.
            flag = cv2.INTER_LINEAR
            if self.scale < 1.0:
                h, w = src.shape[:2]
                w2, h2 = max(1, round(w * self.scale)), max(1, round(h * self.scale))
                src = cv2.resize(src, (w2, h2), interpolation=cv2.INTER_AREA)
                sx, sy = self.scale * w / w2, self.scale * h / h2
                matrix = np.array(
                    [[sx, 0.0, sx * (0.5 - self.x0 * w2 / w) - 0.5], [0.0, sy, sy * (0.5 - self.y0 * h2 / h) - 0.5]],
                    dtype=np.float64,
                )
        out = cv2.warpAffine(
            src,
            matrix,
            (self.size, self.size),
            flags=flag,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        return out.astype(bool) if image.dtype == bool else out

    def intrinsics(self, full: Intrinsics) -> Intrinsics:
        """Intrinsics of the crop as a virtual camera (same pixel convention)."""
        s = self.scale
        return Intrinsics(full.fx * s, full.fy * s, (full.cx - self.x0) * s, (full.cy - self.y0) * s, self.size, self.size)

    def to_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "side": self.side, "size": self.size}


def square_crop_from_box(
    box_xywh: tuple[float, float, float, float],
    size: int,
    image_wh: tuple[int, int],
    margin: float = 1.1,
    border: str = "pad",
    min_side: float = 16.0,
) -> SquareCrop:
    """Make the method's square crop from a box ``(x, y, w, h)`` in full-image pixels.

    The square side is ``max(w, h) · margin`` (at least ``min_side``), centred on the box.
    ``border="pad"`` keeps it centred and zero-pads outside the image; ``border="shift"``
    slides it inside the image when it fits (then it pads only if larger than the image).
    """
    x, y, w, h = (float(v) for v in box_xywh)
    W, H = int(image_wh[0]), int(image_wh[1])
    if not all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
        raise HoryonInputError(f"box must be finite x,y,w,h with w,h > 0, got {box_xywh}")
    if x >= W or y >= H or x + w <= 0 or y + h <= 0:
        raise HoryonInputError(f"box {box_xywh} lies outside the {W}x{H} image")
    if size <= 0:
        raise HoryonInputError(f"crop size must be positive, got {size}")
    if border not in ("pad", "shift"):
        raise HoryonInputError(f"border must be 'pad' or 'shift', got {border!r}")
    side = max(max(w, h) * margin, min_side)
    cx, cy = x + w / 2.0, y + h / 2.0
    x0, y0 = cx - side / 2.0, cy - side / 2.0
    if border == "shift":
        if side <= W:
            x0 = min(max(x0, 0.0), W - side)
        if side <= H:
            y0 = min(max(y0, 0.0), H - side)
    return SquareCrop(x0=x0, y0=y0, side=side, size=int(size))


def box_from_mask(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Tight box ``(x, y, w, h)`` covering the mask's pixels, or ``None`` for an empty mask."""
    v, u = np.nonzero(mask)
    if u.size == 0:
        return None
    x0, y0 = int(u.min()), int(v.min())
    return (x0, y0, int(u.max()) - x0 + 1, int(v.max()) - y0 + 1)


def full_crop(image_wh: tuple[int, int], size: int) -> SquareCrop:
    """The whole image as a square crop (``--crop none``): the longer side fits, the rest is padded."""
    W, H = image_wh
    side = float(max(W, H))
    return SquareCrop(x0=(W - side) / 2.0, y0=(H - side) / 2.0, side=side, size=int(size))
