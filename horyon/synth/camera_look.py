"""A random camera look for rendered views: exposure, saturation, white balance, gamma, blur and noise.

Renders are bright and saturated; real RGB-D cameras (Kinect, RealSense) give darker, duller,
colour-cast, slightly blurred and noisy pictures. A prompt names an object's material colour
("white glue bottle") whatever the camera makes of it (a mid grey in a dim room), so a model
that has only seen renders reads those words off pixels that real cameras do not produce.
Applying a random look to a share of the training views, with the prompts left as they are,
teaches the mapping from dull pixels back to the words people use.

Steps on RGB in [0, 1], per image:

1. saturation: blend towards the pixel's luma by ``1 − s``;
2. white balance: multiply each channel by ``1 + N(0, cast_sigma)``;
3. exposure and gamma: ``exposure · x ** gamma``;
4. blur (Gaussian, σ px) and additive Gaussian noise (σ in [0, 1] units); clip and round.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


@dataclass(frozen=True)
class CameraLook:
    """Ranges the look is drawn from (uniform unless said otherwise)."""

    exposure: tuple[float, float] = (0.45, 1.05)
    saturation: tuple[float, float] = (0.35, 1.0)
    gamma: tuple[float, float] = (0.85, 1.25)
    cast_sigma: float = 0.06  # per-channel gain ~ 1 + N(0, σ)
    blur_px: tuple[float, float] = (0.0, 1.2)
    noise_sigma: tuple[float, float] = (0.0, 0.025)


def apply_camera_look(rgb: np.ndarray, rng: np.random.Generator, look: CameraLook = CameraLook()) -> np.ndarray:
    """(H, W, 3) uint8 RGB → (H, W, 3) uint8 RGB under one random look drawn from ``look``."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"apply_camera_look: expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    x = rgb.astype(np.float32) / 255.0
    s = np.float32(rng.uniform(*look.saturation))
    luma = x @ _LUMA
    x = s * x + (1.0 - s) * luma[..., None]
    x = x * np.clip(1.0 + rng.normal(0.0, look.cast_sigma, 3), 0.7, 1.3).astype(np.float32)
    x = np.float32(rng.uniform(*look.exposure)) * np.clip(x, 0.0, 1.0) ** np.float32(rng.uniform(*look.gamma))
    sigma = float(rng.uniform(*look.blur_px))
    if sigma > 0.05:
        x = cv2.GaussianBlur(x, (0, 0), sigma)
    x = x + np.float32(rng.uniform(*look.noise_sigma)) * rng.standard_normal(x.shape, dtype=np.float32)
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
