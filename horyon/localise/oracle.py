"""Localisers that need no model: the caller's box or mask (oracle / user-given), or the whole image."""

from __future__ import annotations

from horyon.errors import HoryonInputError
from horyon.geometry.crop import box_from_mask
from horyon.core.contracts import ViewHint
from horyon.core.contracts import Localisation
from horyon.core.frame import RGBDFrame


class HintLocaliser:
    """``--crop oracle`` / ``--crop box``: the hint's box, else the tight box of the hint's mask."""

    name = "oracle"
    crop_margin: float | None = None  # use the pipeline's margin

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation:
        if hint.box_xywh is not None:
            return Localisation(tuple(float(v) for v in hint.box_xywh))
        if hint.mask is not None:
            box = box_from_mask(hint.mask)
            if box is None:
                return Localisation(None, score=0.0, reason=f"{frame.name}: the given mask is empty")
            return Localisation(tuple(float(v) for v in box))
        raise HoryonInputError(
            f"{frame.name}: crop mode 'oracle'/'box' needs a box or a mask for this view (or use crop 'none')"
        )


class WholeImageLocaliser:
    """``--crop none``: the whole image (the square crop then pads the shorter side)."""

    name = "none"
    crop_margin: float | None = 1.0

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation:
        return Localisation((0.0, 0.0, float(frame.width), float(frame.height)))
