"""Training augmentations in plain torch: a camera look, colour jitter, camera degradation (blur, noise),
and flips of a view with its geometry.

A flipped view keeps every 3D point: its feature-grid intrinsics become ``fx → −fx, cx → w − cx``
(horizontal) or ``fy → −fy, cy → h − cy`` (vertical), so back-projecting a flipped pixel with the flipped
depth gives the same camera point, and the GT pose T_A→Q stays valid.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from horyon.synth.camera_look import CameraLook, apply_camera_look

if TYPE_CHECKING:
    from horyon.train.config import AugmentConfig

# RGB → YIQ (NTSC); hue rotation is a rotation of the (I, Q) chroma plane.
_RGB2YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=torch.float64)
_YIQ2RGB = torch.linalg.inv(_RGB2YIQ)
_GRAY = torch.tensor([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class JitterParams:
    """Factors of one colour jitter draw: brightness/contrast/saturation multiply, hue in turns (±0.5)."""

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0


def sample_jitter(
    brightness: float, contrast: float, saturation: float, hue: float, generator: torch.Generator | None = None
) -> JitterParams:
    """Draw factors uniformly in ``[1−x, 1+x]`` (``hue`` in ``[−hue, hue]`` turns)."""
    u = torch.rand(4, generator=generator, dtype=torch.float64).tolist()
    return JitterParams(
        1.0 + brightness * (2 * u[0] - 1),
        1.0 + contrast * (2 * u[1] - 1),
        1.0 + saturation * (2 * u[2] - 1),
        hue * (2 * u[3] - 1),
    )


def grayscale(rgb: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) RGB → (..., 1, H, W) luma."""
    w = _GRAY.to(rgb.dtype).to(rgb.device).view(3, 1, 1)
    return (rgb * w).sum(dim=-3, keepdim=True)


def rotate_hue(rgb: torch.Tensor, turns: float) -> torch.Tensor:
    """Rotate hue by ``turns`` (1 = 360°) in YIQ space; (..., 3, H, W) → same shape, not clamped."""
    if turns == 0.0:
        return rgb
    a = 2.0 * math.pi * turns
    c, s = math.cos(a), math.sin(a)
    rot = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=torch.float64)
    M = (_YIQ2RGB @ rot @ _RGB2YIQ).to(rgb.dtype).to(rgb.device)
    return torch.einsum("ij,...jhw->...ihw", M, rgb)


def colour_jitter(rgb: torch.Tensor, p: JitterParams) -> torch.Tensor:
    """Apply brightness, contrast, saturation, hue (that order) to (..., 3, H, W) floats in [0, 1]; clamps to [0, 1]."""
    out = (rgb * p.brightness).clamp(0.0, 1.0)
    mean = grayscale(out).mean(dim=(-2, -1), keepdim=True)
    out = ((out - mean) * p.contrast + mean).clamp(0.0, 1.0)
    gray = grayscale(out)
    out = ((out - gray) * p.saturation + gray).clamp(0.0, 1.0)
    return rotate_hue(out, p.hue).clamp(0.0, 1.0)


@dataclass(frozen=True)
class DegradeParams:
    """One camera-degradation draw: Gaussian blur σ in crop pixels, additive noise std in [0, 1] units."""

    blur_sigma_px: float = 0.0
    noise_std: float = 0.0


def sample_degrade(
    max_blur_sigma_src_px: float, max_noise_std: float, crop_px_per_src_px: float, generator: torch.Generator | None = None
) -> DegradeParams:
    """σ uniform in ``[0, max_blur_sigma_src_px]`` source-image pixels (scaled to the crop), std uniform in ``[0, max]``.

    The blur is drawn in source pixels because that is where a real camera blurs: a small object
    upsampled ×5 into the crop is five times blurrier there than a large one.
    """
    u = torch.rand(2, generator=generator, dtype=torch.float64).tolist()
    return DegradeParams(max_blur_sigma_src_px * u[0] * float(crop_px_per_src_px), max_noise_std * u[1])


def gaussian_blur(rgb: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Separable Gaussian blur of (..., C, H, W) with σ in pixels (kernel radius 3σ, reflect padding)."""
    if sigma_px < 0.3:
        return rgb
    radius = max(1, min(int(math.ceil(3.0 * sigma_px)), min(rgb.shape[-2:]) - 1))
    x = torch.arange(-radius, radius + 1, dtype=rgb.dtype, device=rgb.device)
    k = torch.exp(-0.5 * (x / sigma_px) ** 2)
    k = k / k.sum()
    shape = rgb.shape
    flat = rgb.reshape(-1, 1, *shape[-2:])
    flat = torch.nn.functional.pad(flat, (radius, radius, 0, 0), mode="reflect")
    flat = torch.nn.functional.conv2d(flat, k.view(1, 1, 1, -1))
    flat = torch.nn.functional.pad(flat, (0, 0, radius, radius), mode="reflect")
    flat = torch.nn.functional.conv2d(flat, k.view(1, 1, -1, 1))
    return flat.reshape(shape)


def degrade(rgb: torch.Tensor, p: DegradeParams, generator: torch.Generator | None = None) -> torch.Tensor:
    """Blur then add Gaussian noise to (..., 3, H, W) floats in [0, 1]; clamps to [0, 1].

    Renders are sharp and noiseless (one ray per pixel, aliased edges); real crops are neither.
    """
    out = gaussian_blur(rgb, p.blur_sigma_px)
    if p.noise_std > 0.0:
        noise = torch.randn(out.shape, generator=generator, dtype=out.dtype) * p.noise_std
        out = out + noise.to(out.device)
    return out.clamp(0.0, 1.0)


def camera_look(rgb: torch.Tensor, crop_px_per_src_px: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """One random camera look (:func:`horyon.synth.camera_look.apply_camera_look`) on a (3, H, W) float
    crop in [0, 1], its blur drawn in source-image pixels and scaled to the crop; values are rounded to
    uint8 levels, as the look works on 8-bit images."""
    look = CameraLook()
    look = dataclasses.replace(look, blur_px=tuple(b * float(crop_px_per_src_px) for b in look.blur_px))
    rng = np.random.default_rng(int(torch.randint(2**62, (1,), generator=generator)))
    u8 = (rgb.clamp(0.0, 1.0) * 255.0 + 0.5).to(torch.uint8).permute(1, 2, 0).contiguous().numpy()
    return torch.from_numpy(apply_camera_look(u8, rng, look)).permute(2, 0, 1).to(rgb.dtype) / 255.0


def photometric(rgb: torch.Tensor, augment: AugmentConfig, crop_px_per_src_px: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """With ``augment.camera_look`` > 0 a camera look for that share of views, then colour jitter, then camera
    degradation when ``augment.degrades``: (3, H, W) in [0, 1] → same shape ((..., 3, H, W) without the look).

    Draws, in order, the look (when on), the jitter factors, the degradation and its noise from ``generator``.
    """
    a = augment
    if a.camera_look > 0.0 and float(torch.rand(1, generator=generator)) < a.camera_look:
        if rgb.ndim != 3:
            raise ValueError(f"photometric: the camera look takes one (3, H, W) image, got {tuple(rgb.shape)}")
        rgb = camera_look(rgb, crop_px_per_src_px, generator)
    out = colour_jitter(rgb, sample_jitter(a.brightness, a.contrast, a.saturation, a.hue, generator))
    if a.degrades:
        out = degrade(out, sample_degrade(a.blur_sigma_px, a.noise_std, crop_px_per_src_px, generator), generator)
    return out


def flip_intrinsics(K: torch.Tensor, h: int, w: int, horizontal: bool) -> torch.Tensor:
    """3×3 intrinsics of the mirrored h×w image (continuous coords: u → w − u or v → h − v)."""
    K = K.clone()
    if horizontal:
        K[0, 0] = -K[0, 0]
        K[0, 2] = w - K[0, 2]
    else:
        K[1, 1] = -K[1, 1]
        K[1, 2] = h - K[1, 2]
    return K


def flip_maps(t: torch.Tensor, horizontal: bool) -> torch.Tensor:
    """Mirror the last two (H, W) axes of any (..., H, W) tensor."""
    return torch.flip(t, dims=(-1,) if horizontal else (-2,))
