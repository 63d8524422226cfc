"""Reading and writing images, depth maps and masks with clear errors."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from horyon.errors import HoryonInputError


def _imread(path: str | Path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"file not found: {path}")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise HoryonInputError(f"could not decode image file: {path}")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from any image file OpenCV reads (grey is expanded to 3 channels)."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        raise HoryonInputError(f"{path}: expected an 8-bit colour image, got dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[..., :3]
    return np.ascontiguousarray(img[..., ::-1])


def read_depth_m(path: str | Path, depth_scale_mm: float = 1.0) -> np.ndarray:
    """(H, W) float32 metres from a single-channel 16-bit PNG: raw · depth_scale_mm / 1000."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2:
        raise HoryonInputError(f"{path}: depth must be a single-channel image, got shape {img.shape}")
    if img.dtype not in (np.uint16, np.uint8, np.float32):
        raise HoryonInputError(f"{path}: depth must be uint16 (mm × depth scale), got dtype {img.dtype}")
    if not np.isfinite(depth_scale_mm) or depth_scale_mm <= 0:
        raise HoryonInputError(f"depth scale must be a positive number of mm per unit, got {depth_scale_mm}")
    return (img.astype(np.float64) * (depth_scale_mm / 1000.0)).astype(np.float32)


def read_mask(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) bool mask from a PNG (non-zero = object). ``shape`` (H, W) is checked when given."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.ndim == 3:
        img = img.max(axis=2)
    mask = img > 0
    if shape is not None and mask.shape != tuple(shape):
        raise HoryonInputError(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, expected {shape[1]}x{shape[0]}")
    return mask


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write a PNG atomically. RGB (H, W, 3) uint8 is converted to OpenCV's BGR."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = image
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise HoryonInputError(f"could not encode PNG for {path}")
    atomic_write_bytes(path, buf.tobytes())


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file beside ``path`` and rename: never a half-written file.

    The file gets the permissions ``open`` would give it (0o666 less the umask); ``mkstemp``'s
    owner-only 0o600 would hide shared results, pictures and checkpoints from colleagues.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))
