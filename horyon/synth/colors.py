"""Colour words computed from pixels: each pixel gets a basic colour name from its hue, saturation and
value; an object's colour phrase names the one or two most frequent ones, each with a shade word
("dark green", "light blue", "off-white") when its pixels are on average far from the plain colour."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

COLOUR_NAMES = ("red", "orange", "yellow", "green", "teal", "blue", "purple", "pink", "brown", "white", "grey",
                "black")

# Hue bins in degrees [0, 360): (upper bound, name), checked in order.
_HUE_BINS = ((15, "red"), (40, "orange"), (70, "yellow"), (165, "green"), (195, "teal"), (255, "blue"),
             (290, "purple"), (340, "pink"), (360, "red"))

# Colours judged most unlike each one, used for misleading prompts.
OPPOSITES = {
    "red": ("green", "blue", "teal", "white"), "orange": ("blue", "purple", "teal"),
    "yellow": ("blue", "purple", "black"), "green": ("red", "pink", "purple"), "teal": ("red", "orange", "brown"),
    "blue": ("yellow", "orange", "red"), "purple": ("yellow", "green", "orange"), "pink": ("green", "black", "teal"),
    "brown": ("blue", "white", "pink"), "white": ("black", "red", "blue"), "grey": ("yellow", "red", "pink"),
    "black": ("white", "yellow", "pink"),
}


def pixel_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) uint8 or float [0, 1] RGB → hue in degrees [0, 360), saturation and value in [0, 1], each (N,)."""
    rgb = np.asarray(rgb)
    rgb_u8 = (np.clip(rgb, 0, 1) * 255).astype(np.uint8) if rgb.dtype != np.uint8 else rgb
    hsv = cv2.cvtColor(rgb_u8.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(np.float64)
    return hsv[:, 0] * 360.0 / 256.0, hsv[:, 1] / 255.0, hsv[:, 2] / 255.0


def exposure_gained(rgb: np.ndarray, target_value: float, max_gain: float = 4.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB times the one gain that brings its median HSV value (max of R, G, B) to
    ``target_value`` ∈ (0, 1], the gain clipped to [1 / ``max_gain``, ``max_gain``], the pixels at 255.

    A colour word depends on the exposure ("white" and "grey", "yellow" and "brown" differ by value
    alone), and a camera's exposure is set by the whole scene, not by the object."""
    if not 0.0 < target_value <= 1.0:
        raise ValueError(f"target_value must be in (0, 1], got {target_value}")
    rgb = np.asarray(rgb)
    median = float(np.median(rgb.max(axis=-1))) / 255.0
    gain = float(np.clip(target_value / max(median, 1e-3), 1.0 / max_gain, max_gain))
    return np.clip(rgb.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)


def pixel_colour_names(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 or float [0, 1] RGB → (N,) int indices into ``COLOUR_NAMES``."""
    return hsv_colour_names(*pixel_hsv(rgb))


def hsv_colour_names(hue: np.ndarray, sat: np.ndarray, val: np.ndarray) -> np.ndarray:
    """Colour-name indices of pixels given as :func:`pixel_hsv` returns them."""
    idx = {n: i for i, n in enumerate(COLOUR_NAMES)}
    names = np.full(len(hue), idx["grey"], np.int64)
    upper = np.array([b for b, _ in _HUE_BINS])
    hue_name = np.array([idx[n] for _, n in _HUE_BINS])[np.searchsorted(upper, hue, side="right").clip(0, len(upper) - 1)]
    chromatic = sat >= 0.25 + 0.15 * (val < 0.35)
    names[chromatic] = hue_name[chromatic]
    warm = np.isin(names, [idx["red"], idx["orange"], idx["yellow"]]) & chromatic
    names[warm & (val < 0.62) & (hue >= 12) & (hue < 60)] = idx["brown"]
    names[warm & (val < 0.45)] = idx["brown"]
    names[(names == idx["red"]) & (sat < 0.55) & (val > 0.75)] = idx["pink"]
    achrom = ~chromatic
    names[achrom & (val >= 0.78)] = idx["white"]
    names[achrom & (val < 0.78)] = idx["grey"]
    names[val < 0.2] = idx["black"]
    names[achrom & (val < 0.3)] = idx["black"]
    return names


_CHROMATIC = ("red", "orange", "yellow", "green", "teal", "blue", "purple", "pink")


def shade_word(name: str, mean_sat: float, mean_val: float) -> str:
    """The shade of a colour name from its pixels' mean HSV saturation and value (both in [0, 1]):
    "dark", "light", "off-" (white) or "". The limits keep the palette's plain colours unshaded."""
    if name in _CHROMATIC:
        if mean_val < 0.45:
            return "dark"
        if name != "pink" and mean_val >= 0.8 and mean_sat < 0.45:
            return "light"
    elif name == "brown" and mean_val < 0.28:
        return "dark"
    elif name == "grey":
        return "dark" if mean_val < 0.35 else "light" if mean_val > 0.7 else ""
    elif name == "white" and mean_sat >= 0.15:
        return "off-"
    return ""


@dataclass(frozen=True)
class ColourSummary:
    """Colour names of a set of pixels, most frequent first, with their pixel fractions and shade words."""

    names: tuple[str, ...]
    fractions: tuple[float, ...]
    shades: tuple[str, ...] = ()

    def _shaded(self, k: int) -> str:
        shade = self.shades[k] if k < len(self.shades) else ""
        if shade == "off-":
            return "off-" + self.names[k]
        return f"{shade} {self.names[k]}" if shade else self.names[k]

    @property
    def phrase(self) -> str:
        """"red", "dark green" or "red and off-white" (a second colour is named when it covers ≥ 25 % of
        the pixels)."""
        if len(self.names) > 1 and self.fractions[1] >= 0.25:
            return f"{self._shaded(0)} and {self._shaded(1)}"
        return self._shaded(0)

    @property
    def named(self) -> tuple[str, ...]:
        """The basic colour names the phrase uses, without shade words."""
        return self.names[:2] if len(self.names) > 1 and self.fractions[1] >= 0.25 else self.names[:1]


def summarise_colours(rgb: np.ndarray) -> ColourSummary:
    """Colour names of (N, 3) pixels (uint8, or float in [0, 1]) sorted by frequency."""
    if len(rgb) == 0:
        raise ValueError("summarise_colours: no pixels")
    hue, sat, val = pixel_hsv(rgb)
    names = hsv_colour_names(hue, sat, val)
    counts = np.bincount(names, minlength=len(COLOUR_NAMES))
    order = np.argsort(-counts, kind="stable")
    order = order[counts[order] > 0]
    frac = counts[order] / counts.sum()
    mean_sat, mean_val = (np.bincount(names, v, minlength=len(COLOUR_NAMES)) / np.maximum(counts, 1) for v in (sat, val))
    shades = tuple(shade_word(COLOUR_NAMES[i], float(mean_sat[i]), float(mean_val[i])) for i in order)
    return ColourSummary(tuple(COLOUR_NAMES[i] for i in order), tuple(float(f) for f in frac), shades)


def misleading_colour(summary: ColourSummary, rng: np.random.Generator) -> str:
    """A colour word clearly unlike any named colour of the object."""
    present = set(summary.names[:3])
    choices = [c for c in OPPOSITES[summary.names[0]] if c not in present]
    if not choices:
        choices = [c for c in COLOUR_NAMES if c not in present]
    return str(rng.choice(choices))
