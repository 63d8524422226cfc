"""Pieces of the generator: colour naming from rendered pixels, shading, depth noise, shapes."""

from __future__ import annotations

import numpy as np
import pytest

from horyon.render.raycast import Renderer
from horyon.render.shading import Light, albedo_image, corner_normals, sample_texture, shade
from horyon.synth import shapes, textures
from horyon.synth.catalog import SynthObject, to_mesh
from horyon.synth.colors import COLOUR_NAMES, summarise_colours
from horyon.synth.noise import add_depth_noise
from horyon.synth.prompts import object_prompts, rendered_colours


@pytest.mark.parametrize("colour", ["red", "green", "blue", "yellow", "white", "black", "orange", "purple"])
def test_colour_words_come_from_rendered_pixels(colour: str) -> None:
    tex = textures.solid(textures.PALETTE[colour])
    obj = SynthObject(obj_id=1, name="bottle", shape_word="narrow-necked", material="plastic", pattern="solid",
                      mesh=to_mesh(shapes.bottle(35, 200), tex, "obj"))
    obj.colours = rendered_colours(obj)
    assert obj.colours.phrase == colour
    p = object_prompts(obj, np.random.default_rng(0))
    assert p["standard"] == f"{colour} plastic bottle"
    assert p["generic"] == "bottle" and p["no_name"] == f"{colour} plastic narrow-necked object"
    wrong = p["misleading"].split()[0]
    assert wrong in COLOUR_NAMES and wrong != colour and p["misleading"].endswith("plastic bottle")


def test_two_colour_phrase() -> None:
    rgb = np.concatenate([np.tile([[200, 30, 30]], (60, 1)), np.tile([[235, 235, 230]], (40, 1))]).astype(np.uint8)
    assert summarise_colours(rgb).phrase == "red and white"


@pytest.mark.parametrize("rgb, phrase", [
    ((20, 80, 25), "dark green"), ((20, 35, 100), "dark blue"), ((150, 175, 235), "light blue"),
    ((235, 215, 190), "off-white"), ((85, 85, 85), "dark grey"), ((185, 185, 185), "light grey"),
    ((60, 35, 15), "dark brown"),
])
def test_shade_words(rgb: tuple[int, int, int], phrase: str) -> None:
    assert summarise_colours(np.tile([rgb], (50, 1)).astype(np.uint8)).phrase == phrase


def test_shade_words_in_two_colour_phrase_and_named() -> None:
    rgb = np.concatenate([np.tile([[20, 80, 25]], (60, 1)), np.tile([[235, 215, 190]], (40, 1))]).astype(np.uint8)
    s = summarise_colours(rgb)
    assert s.phrase == "dark green and off-white" and s.named == ("green", "white")


def test_shaded_textures_are_named_by_their_pixels() -> None:
    def shaded_share(shades: float) -> float:
        rng = np.random.default_rng(3)
        phrases = [summarise_colours(textures.random_object_texture(rng, ["solid"], shades).image.reshape(-1, 3)).phrase
                   for _ in range(60)]
        return float(np.mean([p.startswith(("dark ", "light ", "off-")) for p in phrases]))

    assert shaded_share(1.0) >= 0.4  # washed-out shades are often plain "white"
    assert shaded_share(0.0) <= 0.15  # the palette's own colours stay plain


def test_texture_lookup_and_uv_convention() -> None:
    tex = np.zeros((4, 4, 3), np.uint8)
    tex[0] = 255  # top row white: v near 1 is the top
    uv = np.array([[0.5, 0.99], [0.5, 0.01]])
    out = sample_texture(tex, uv, wrap=False)
    assert out[0].min() > 0.99 and out[1].max() < 0.01


def test_textured_render_and_shading() -> None:
    tex = textures.checks(np.array([250, 250, 250]), np.array([10, 10, 10]), 4)
    mesh = to_mesh(shapes.box(100, 100, 100), tex, "box")
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0, 0, 400]
    out = Renderer(64, 64).render([mesh], [T], K)
    alb = albedo_image(out, [mesh])
    hit = out.object_index == 0
    assert hit.sum() > 500 and alb[hit].max() > 0.9 and alb[hit].min() < 0.1
    rays = np.dstack([np.zeros((64, 64, 2), np.float32), np.ones((64, 64), np.float32)])
    normals = np.zeros((64, 64, 3), np.float32)
    normals[..., 2] = -1
    ones = np.ones((64, 64), np.float32)
    lit = shade(alb, normals, rays, Light((0, 0, -1), 0.7, 0.3), 0 * ones, ones)
    dark = shade(alb, normals, rays, Light((0, 0, -1), 0.7, 0.3), 0 * ones, ones, lit=0 * ones)
    assert np.allclose(lit[hit], alb[hit] * 1.0, atol=1e-5) and np.allclose(dark[hit], alb[hit] * 0.3, atol=1e-5)


def test_corner_normals_keep_sharp_box_edges_and_smooth_cylinders() -> None:
    box = shapes.box(10, 10, 10)
    n = corner_normals(box.vertices, box.faces)
    axes = np.abs(n).max(axis=2)
    assert np.allclose(axes, 1.0, atol=1e-6)  # every corner normal is a face axis: no smoothing across 90°
    cyl = shapes.cylinder(10, 20, segments=32)
    n = corner_normals(cyl.vertices, cyl.faces)
    tri = cyl.vertices[cyl.faces]
    real = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-9
    n, tri = n[real], tri[real]  # the caps' fans include zero-area triangles at the axis
    side = np.abs(n[..., 2]) < 0.5
    radial = np.linalg.norm(tri[..., :2], axis=-1)
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0)
    assert side.sum() > 100 and np.all(radial[side] > 9.9)


def test_depth_noise() -> None:
    depth = np.full((60, 80), 800.0, np.float32)
    depth[20:40, 30:50] = 500.0
    depth[:, :5] = 0.0
    a = add_depth_noise(depth, np.random.default_rng(0))
    b = add_depth_noise(depth, np.random.default_rng(0))
    assert np.array_equal(a, b) and (a >= 0).all()
    assert (a[:, :5] == 0).all()
    valid = a > 0
    assert 0.9 < valid[:, 5:].mean() < 1.0
    assert 0.5 < np.std(a[valid & (depth == 800)] - 800) < 5.0


def test_shapes_have_uvs_in_range() -> None:
    for m in (shapes.can(30, 100), shapes.bottle(30, 180), shapes.cup(40, 90), shapes.bowl(70, 50),
              shapes.sphere(40), shapes.torus(40, 10), shapes.box(50, 60, 70), shapes.extrude(shapes.star_polygon(5, 50, 20), 20)):
        assert m.uvs.shape == (len(m.vertices), 2) and m.uvs.min() >= -1e-9 and m.uvs.max() <= 1 + 1e-9
        assert m.faces.max() < len(m.vertices)


def test_pybullet_source_when_installed() -> None:
    pytest.importorskip("pybullet_data")
    from horyon.synth.sources import make_objects

    duck, ball = make_objects(["pybullet"], 2, seed=0)
    assert (duck.name, ball.name) == ("rubber duck", "soccer ball")
    assert duck.mesh.texture is not None and 80 <= duck.diameter_mm <= 130
    duck.colours = rendered_colours(duck)
    assert duck.colours.names[0] == "yellow"
    assert object_prompts(duck, np.random.default_rng(0))["standard"] == "small yellow rubber duck"
