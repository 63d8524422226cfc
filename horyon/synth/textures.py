"""Procedural textures (H, W, 3) uint8 RGB, and the image data that ships in the environment.

Patterns: solid, stripes, checks, noise, gradient, printed label (OpenCV text), photo (image crops).
Each pattern has the adjective the prompts use (``PATTERN_WORDS``); colour words are never taken from
here but computed from rendered pixels (:mod:`horyon.synth.colors`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

TEXTURE_SIZE = 256

# Anchor colours the generator draws from (RGB); the names here are only for choosing contrasting pairs.
PALETTE: dict[str, tuple[int, int, int]] = {
    "red": (200, 30, 30), "orange": (240, 130, 20), "yellow": (240, 210, 30), "green": (40, 160, 50),
    "teal": (20, 150, 150), "blue": (30, 70, 200), "purple": (120, 50, 170), "pink": (240, 120, 180),
    "brown": (120, 70, 30), "white": (235, 235, 230), "grey": (128, 128, 128), "black": (25, 25, 25),
}

PATTERN_WORDS: dict[str, str] = {
    "solid": "", "stripes": "striped", "rings": "striped", "checks": "checkered", "noise": "mottled",
    "gradient": "", "label": "printed", "photo": "patterned",
}

# Patterns under which a solid of revolution keeps its continuous symmetry about z.
ROTATION_INVARIANT_PATTERNS = {"solid", "rings", "gradient"}

LABEL_WORDS = ["HORYON", "COLA", "SODA", "TEA", "MILK", "JUICE", "OIL", "SOUP", "BEANS", "SALT", "RICE",
               "PASTA", "GLUE", "PAINT", "BOLTS", "TOYS", "FRAGILE", "DEMO", "BOP", "CAFE", "ZEST", "MINT"]

IMAGE_SOURCES = {
    "sklearn china.jpg": "scikit-learn sample image (CC BY 2.0, danielbuechele on Flickr)",
    "sklearn flower.jpg": "scikit-learn sample image (CC BY 2.0, vultilion on Flickr)",
}


@dataclass
class Texture:
    """A texture image and the pattern that made it."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    pattern: str
    source: str = "procedural"


def jitter(rgb: tuple[int, int, int], rng: np.random.Generator, amount: float = 18.0) -> np.ndarray:
    """An anchor colour with a random per-channel offset, (3,) float."""
    return np.clip(np.asarray(rgb, dtype=np.float64) + rng.normal(0.0, amount, 3), 0, 255)


def shade(c: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A darker (p 0.45), lighter (0.35) or washed-out near-white (0.2) version of colour ``c`` (3,) float
    RGB: real objects are dark green or off-white as often as they are the palette's pure hues."""
    kind = rng.random()
    c = np.asarray(c, np.float64)
    if kind < 0.45:
        return c * rng.uniform(0.25, 0.55)
    if kind < 0.8:
        return c + (255.0 - c) * rng.uniform(0.35, 0.65)
    return c + (np.array([240.0, 238.0, 232.0]) - c) * rng.uniform(0.75, 0.9)


def solid(c: np.ndarray, size: int = TEXTURE_SIZE) -> np.ndarray:
    return np.broadcast_to(np.asarray(c, dtype=np.uint8), (size, size, 3)).copy()


def stripes(c1: np.ndarray, c2: np.ndarray, n: int, along_v: bool, size: int = TEXTURE_SIZE) -> np.ndarray:
    """``n`` stripe pairs; ``along_v`` = bands stacked up the object (rings on a solid of revolution)."""
    t = np.arange(size) * n / size
    band = (np.floor(t * 2) % 2).astype(bool)
    sel = band[:, None] if along_v else band[None, :]
    return np.where(np.broadcast_to(sel, (size, size))[..., None], np.asarray(c2, np.uint8), np.asarray(c1, np.uint8))


def checks(c1: np.ndarray, c2: np.ndarray, n: int, size: int = TEXTURE_SIZE) -> np.ndarray:
    t = (np.arange(size) * n // size) % 2
    sel = (t[:, None] ^ t[None, :]).astype(bool)
    return np.where(sel[..., None], np.asarray(c2, np.uint8), np.asarray(c1, np.uint8))


def value_noise(rng: np.random.Generator, size: int = TEXTURE_SIZE, cells: int = 8, octaves: int = 3) -> np.ndarray:
    """(size, size) smooth noise in [0, 1] that tiles seamlessly (sums of bicubic-upsampled periodic grids)."""
    acc = np.zeros((size, size), np.float64)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = cells * 2**o
        pad = 2
        grid = np.pad(rng.random((n, n)), pad, mode="wrap")  # periodic grid: the texture wraps cleanly
        up = cv2.resize(grid, (size * (n + 2 * pad) // n, size * (n + 2 * pad) // n), interpolation=cv2.INTER_CUBIC)
        off = size * pad // n
        acc += amp * up[off:off + size, off:off + size]
        total += amp
        amp *= 0.5
    acc /= total
    return np.clip((acc - acc.min()) / max(np.ptp(acc), 1e-9), 0.0, 1.0)


def blend(c1: np.ndarray, c2: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel mix of two colours by ``t`` (H, W) in [0, 1]."""
    c1 = np.asarray(c1, np.float64)
    c2 = np.asarray(c2, np.float64)
    return np.clip(c1 + (c2 - c1) * t[..., None], 0, 255).astype(np.uint8)


def noise(c1: np.ndarray, c2: np.ndarray, rng: np.random.Generator, size: int = TEXTURE_SIZE) -> np.ndarray:
    return blend(c1, c2, value_noise(rng, size, cells=int(rng.integers(4, 12))) ** 1.5)


def gradient(c1: np.ndarray, c2: np.ndarray, size: int = TEXTURE_SIZE) -> np.ndarray:
    return blend(c1, c2, np.broadcast_to(np.linspace(0.0, 1.0, size)[:, None], (size, size)))


def label(c_body: np.ndarray, c_band: np.ndarray, c_text: np.ndarray, word: str, rng: np.random.Generator,
          size: int = TEXTURE_SIZE) -> np.ndarray:
    """Body colour with a horizontal label band carrying a printed word (repeated around the object)."""
    img = solid(c_body, size)
    top, bottom = int(size * rng.uniform(0.25, 0.4)), int(size * rng.uniform(0.6, 0.75))
    img[size - bottom:size - top] = np.asarray(c_band, np.uint8)
    scale = (bottom - top) / 40.0
    for x0 in (int(size * 0.03), int(size * 0.53)):
        cv2.putText(img, word[:6], (x0, size - top - int((bottom - top) * 0.3)), cv2.FONT_HERSHEY_DUPLEX,
                    scale * 0.55, tuple(int(c) for c in c_text), max(1, int(scale)), cv2.LINE_AA)
    return img


@lru_cache(maxsize=1)
def shipped_images() -> tuple[tuple[str, np.ndarray], ...]:
    """Photos that ship inside installed packages, as ((source name, (H, W, 3) uint8 RGB), ...)."""
    found = []
    try:
        import sklearn.datasets

        folder = Path(sklearn.datasets.__file__).parent / "images"
        for name in ("china.jpg", "flower.jpg"):
            img = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
            if img is not None:
                found.append((f"sklearn {name}", np.ascontiguousarray(img[..., ::-1])))
    except ImportError:
        pass
    return tuple(found)


def photo_crop(rng: np.random.Generator, size: int = TEXTURE_SIZE) -> tuple[np.ndarray, str] | None:
    """A random square crop of a shipped photo, resized to ``size``; None when no photo is installed."""
    imgs = shipped_images()
    if not imgs:
        return None
    name, img = imgs[int(rng.integers(len(imgs)))]
    h, w = img.shape[:2]
    s = int(rng.uniform(0.25, 0.7) * min(h, w))
    y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
    return cv2.resize(img[y:y + s, x:x + s], (size, size), interpolation=cv2.INTER_AREA), name


def two_colours(rng: np.random.Generator) -> tuple[str, str]:
    """Two different palette names."""
    names = list(PALETTE)
    i, j = rng.choice(len(names), 2, replace=False)
    return names[i], names[j]


def random_object_texture(rng: np.random.Generator, patterns: list[str], shades: float = 0.0) -> Texture:
    """A texture for an object, with a pattern drawn from ``patterns``; each of its two colours is a
    :func:`shade` of its palette colour with probability ``shades``."""
    pattern = str(rng.choice(patterns))
    n1, n2 = two_colours(rng)
    c1, c2 = jitter(PALETTE[n1], rng), jitter(PALETTE[n2], rng)
    if shades > 0.0:  # no draw at 0: datasets made without shades keep their random streams
        c1, c2 = (shade(c, rng) if rng.random() < shades else c for c in (c1, c2))
    if pattern == "solid":
        return Texture(solid(c1), pattern)
    if pattern == "stripes":
        return Texture(stripes(c1, c2, int(rng.integers(3, 9)), along_v=False), pattern)
    if pattern == "rings":
        return Texture(stripes(c1, c2, int(rng.integers(2, 6)), along_v=True), pattern)
    if pattern == "checks":
        return Texture(checks(c1, c2, int(rng.integers(4, 12))), pattern)
    if pattern == "noise":
        return Texture(noise(c1, c2, rng), pattern)
    if pattern == "gradient":
        return Texture(gradient(c1, c2), pattern)
    if pattern == "label":
        text_c = np.array([20, 20, 20]) if c2.mean() > 128 else np.array([240, 240, 240])
        return Texture(label(c1, c2, text_c, str(rng.choice(LABEL_WORDS)), rng), pattern)
    if pattern == "photo":
        got = photo_crop(rng)
        if got is not None:
            return Texture(got[0], pattern, source=got[1])
        return Texture(noise(c1, c2, rng), "noise")
    raise ValueError(f"unknown texture pattern {pattern!r}")


def support_texture(rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """A table-top texture and how many times it tiles across the 3 m support plane."""
    kind = int(rng.integers(5))
    if kind == 0:  # wood grain: stretched noise in browns
        base = jitter(PALETTE["brown"], rng, 25) * rng.uniform(0.8, 1.6)
        t = cv2.resize(value_noise(rng, 64, cells=16), (TEXTURE_SIZE, TEXTURE_SIZE))
        grain = (np.sin(np.linspace(0, 40, TEXTURE_SIZE)[None, :] + 6 * t) + 1) / 2
        return blend(np.clip(base, 0, 255), np.clip(base * 0.6, 0, 255), grain), int(rng.integers(6, 14))
    if kind == 1:
        a, b = two_colours(rng)
        return checks(jitter(PALETTE[a], rng) * 0.8, jitter(PALETTE[b], rng) * 0.8, 8), int(rng.integers(2, 6))
    if kind == 2:
        got = photo_crop(rng)
        if got is not None:
            return got[0], int(rng.integers(2, 5))
    if kind == 3:
        a, b = two_colours(rng)
        return noise(jitter(PALETTE[a], rng), jitter(PALETTE[b], rng), rng), int(rng.integers(4, 12))
    c = rng.uniform(60, 220, 3)
    return noise(c, c * rng.uniform(0.6, 0.9), rng), int(rng.integers(4, 16))


def background_image(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 fill for pixels where no surface is hit (walls, far room)."""
    got = photo_crop(rng, 256) if rng.random() < 0.5 else None
    if got is not None:
        img = cv2.GaussianBlur(got[0], (0, 0), 3)
    else:
        c1, c2 = rng.uniform(30, 230, 3), rng.uniform(30, 230, 3)
        img = blend(c1, c2, value_noise(rng, 256, cells=3))
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)


def atlas(images: list[np.ndarray]) -> np.ndarray:
    """Side-by-side atlas of equally sized textures (pairs with ``shapes.merge(uv_tiles=True)``)."""
    return np.concatenate(images, axis=1)
