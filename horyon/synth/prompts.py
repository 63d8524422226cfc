"""Descriptive prompts for synthetic objects, with colour words computed from rendered pixels.

The object is rendered alone from a ring of canonical views; the surface colours of its visible pixels
(the renderer's albedo, i.e. before lighting, so a shadow does not turn red into brown) are named with
:func:`horyon.synth.colors.summarise_colours`.
"""

from __future__ import annotations

import numpy as np

from horyon.data.prompts import PROMPT_FIELDS
from horyon.render.raycast import Renderer
from horyon.render.shading import albedo_image
from horyon.synth.catalog import SynthObject
from horyon.synth.colors import ColourSummary, misleading_colour, summarise_colours
from horyon.synth.scene import look_at
from horyon.synth.textures import PATTERN_WORDS

PROMPT_KEYS = PROMPT_FIELDS


def rendered_colours(obj: SynthObject, size_px: int = 96, views: int = 8) -> ColourSummary:
    """Colour summary of the object's visible pixels over ``views`` canonical views around it, from 20° and
    55° above (objects stand on tables: their undersides are never seen)."""
    d = 2.5 * max(obj.diameter_mm, 1.0)
    f = 1.2 * size_px
    K = np.array([[f, 0, size_px / 2], [0, f, size_px / 2], [0, 0, 1.0]])
    renderer = Renderer(size_px, size_px)
    pixels = []
    for k in range(views):
        az = 2 * np.pi * k / views
        el = np.radians(20.0 if k % 2 == 0 else 55.0)
        eye = d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T = look_at(eye, np.zeros(3))  # model z up, as the object stands
        out = renderer.render([obj.mesh], [T], K)
        pixels.append(albedo_image(out, [obj.mesh])[out.object_index == 0])
    return summarise_colours(np.concatenate(pixels))


def object_prompts(obj: SynthObject, rng: np.random.Generator) -> dict[str, str]:
    """{"name", "standard", "generic", "no_name", "misleading"} for an object whose ``colours`` are set."""
    if obj.colours is None:
        raise ValueError(f"object {obj.obj_id}: colours not computed (call rendered_colours first)")
    pattern = PATTERN_WORDS.get(obj.pattern, "")
    size = obj.size_class if obj.size_class != "medium" else ""

    name_words = set(obj.name.split())

    def words(*parts: str, named: bool = True) -> str:
        # skip empty parts, and attributes the name already says ("rubber" in "rubber duck")
        kept = [p for p in parts[:-1] if p and not (named and p in name_words)]
        return " ".join(kept + [parts[-1]])

    colour = obj.colours.phrase
    wrong = misleading_colour(obj.colours, rng)
    return {
        "name": obj.name,
        "standard": words(size, colour, pattern, obj.material, obj.name),
        "generic": obj.name,
        "no_name": words(size, colour, pattern, obj.material, obj.shape_word, "object", named=False),
        "misleading": words(size, wrong, pattern, obj.material, obj.name),
    }
