"""Synthetic objects: a mesh (mm, centred), a texture, a material, a name, and BOP symmetries.

Procedural categories are built here; meshes from packages or folders come from :mod:`horyon.synth.sources`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from horyon.core.mesh import Mesh
from horyon.render.shading import Material, corner_normals
from horyon.synth import shapes, textures
from horyon.synth.colors import ColourSummary

MATERIALS: dict[str, Material] = {
    "plastic": Material(0.35, 40.0), "metal": Material(0.9, 90.0), "ceramic": Material(0.5, 80.0),
    "wooden": Material(0.05, 8.0), "cardboard": Material(0.02, 4.0), "rubber": Material(0.08, 10.0),
    "foam": Material(0.0, 1.0), "leather": Material(0.25, 20.0), "plush": Material(0.0, 1.0),
}


@dataclass
class SynthObject:
    """One object of the generated dataset (or a distractor, ``obj_id`` = 0)."""

    obj_id: int
    name: str  # generic name, e.g. "bottle"
    shape_word: str  # shape adjective for name-free prompts, e.g. "cylindrical"
    material: str
    pattern: str
    mesh: Mesh  # mm, bounding box centred on the origin, z up
    source: str = "procedural"
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)  # 4×4, mm
    symmetries_continuous: list[dict] = field(default_factory=list)  # {"axis": [...], "offset": [...] mm}
    can_lie: bool = False  # may be placed lying on its side
    colours: ColourSummary | None = None  # computed from rendered pixels (horyon.synth.prompts)
    _normals: np.ndarray | None = None

    @property
    def normals(self) -> np.ndarray:
        """(F, 3, 3) smoothed corner normals in the model frame (cached)."""
        if self._normals is None:
            self._normals = corner_normals(self.mesh.vertices, self.mesh.faces)
        return self._normals

    @property
    def material_params(self) -> Material:
        return MATERIALS.get(self.material, MATERIALS["plastic"])

    @property
    def diameter_mm(self) -> float:
        return self.mesh.diameter

    @property
    def size_class(self) -> str:
        d = self.diameter_mm
        return "small" if d < 100.0 else ("medium" if d < 220.0 else "large")


def rot(axis: str, angle: float) -> np.ndarray:
    """3×3 rotation about a coordinate axis by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _pose(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def rotations_about_z(n: int, flip: bool) -> list[np.ndarray]:
    """Non-identity discrete symmetries: n-fold about z, optionally composed with a half turn about x."""
    out = [_pose(rot("z", 2 * np.pi * k / n)) for k in range(1, n)]
    if flip:
        out += [_pose(rot("x", np.pi) @ rot("z", 2 * np.pi * k / n)) for k in range(n)]
    return out


Z_AXIS = {"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}
X_AXIS = {"axis": [1.0, 0.0, 0.0], "offset": [0.0, 0.0, 0.0]}


def to_mesh(uvmesh: shapes.UVMesh, texture: np.ndarray, name: str) -> Mesh:
    """Renderer mesh, centred, with UV texture and per-vertex colours sampled from it (for PLY export)."""
    from horyon.render.shading import sample_texture

    m = uvmesh.centred()
    colours = (sample_texture(texture, m.uvs, wrap=False) * 255).round().astype(np.uint8)
    return Mesh(m.vertices, m.faces, vertex_colors=colours, face_uvs=m.uvs[m.faces], texture=texture, name=name)


# category → (patterns, materials)
CATEGORIES: dict[str, tuple[list[str], list[str]]] = {
    "box": (["solid", "label", "photo", "checks", "stripes", "noise"], ["cardboard", "plastic", "wooden"]),
    "can": (["solid", "rings", "label", "stripes", "gradient"], ["metal"]),
    "bottle": (["solid", "rings", "label", "gradient", "stripes"], ["plastic"]),
    "mug": (["solid", "rings", "label", "checks", "stripes"], ["ceramic", "plastic"]),
    "bowl": (["solid", "rings", "noise", "checks"], ["ceramic", "plastic", "wooden"]),
    "cup": (["solid", "rings", "stripes", "label"], ["plastic", "cardboard"]),
    "ball": (["solid", "stripes", "checks", "rings", "noise"], ["rubber", "plastic"]),
    "ring": (["solid", "stripes", "noise"], ["rubber", "plastic", "metal"]),
    "star": (["solid", "noise", "checks"], ["wooden", "plastic", "foam"]),
    "hexagonal block": (["solid", "noise", "stripes"], ["wooden", "plastic", "foam"]),
    "cross-shaped block": (["solid", "noise", "checks"], ["wooden", "plastic", "foam"]),
    "traffic cone": (["solid", "rings"], ["plastic", "rubber"]),
    "mallet": (["solid", "noise"], ["wooden", "rubber"]),
}

SHAPE_WORDS = {
    "box": "rectangular", "can": "cylindrical", "bottle": "narrow-necked", "mug": "round handled",
    "bowl": "round open", "cup": "round open", "ball": "spherical", "ring": "toroidal", "star": "five-pointed",
    "hexagonal block": "hexagonal", "cross-shaped block": "cross-shaped", "traffic cone": "conical",
    "mallet": "long-handled",
}


def _geometry(category: str, rng: np.random.Generator, tex: textures.Texture) -> tuple[shapes.UVMesh, np.ndarray, list, list, bool]:
    """Mesh (+ texture atlas), discrete and continuous symmetries, and whether it may lie on its side."""
    u = rng.uniform
    invariant = tex.pattern in textures.ROTATION_INVARIANT_PATTERNS
    solid = tex.pattern == "solid"
    img = tex.image
    if category == "box":
        m = shapes.box(u(50, 200), u(40, 150), u(30, 200))
        return m, img, (rotations_about_z(2, True) if solid else []), [], True
    if category == "can":
        m = shapes.can(u(28, 40), u(90, 135))
        return m, img, [], ([Z_AXIS] if invariant else []), True
    if category == "bottle":
        m = shapes.bottle(u(25, 45), u(150, 260))
        return m, img, [], ([Z_AXIS] if invariant else []), True
    if category in ("mug", "cup"):
        r, h = u(35, 50), u(75, 115)
        body = shapes.cup(r, h, wall=4.0, taper=u(0.8, 0.95) if category == "cup" else 1.0)
        if category == "cup":
            return body, img, [], ([Z_AXIS] if invariant else []), True
        minor = u(5, 8)
        major = h * 0.28
        handle = shapes.torus(major, minor, arc=np.pi, segments=24, rings=12)
        # the half torus lies in the xy-plane (y ≥ 0); turn it into the xz-plane bulging towards +x,
        # its ends on the body wall
        handle = handle.transformed(rot("x", np.pi / 2), np.zeros(3))
        handle = handle.transformed(rot("y", np.pi / 2), np.array([r - 1.0, minor, h * 0.5]))
        handle_tex = textures.solid(img[img.shape[0] // 2, 0])
        return shapes.merge([body, handle]), textures.atlas([img, handle_tex]), [], [], False
    if category == "bowl":
        m = shapes.bowl(u(60, 100), u(40, 70))
        return m, img, [], ([Z_AXIS] if invariant else []), False
    if category == "ball":
        m = shapes.sphere(u(30, 75))
        cont = [Z_AXIS, X_AXIS] if solid else ([Z_AXIS] if invariant else [])
        return m, img, [], cont, False
    if category == "ring":
        m = shapes.torus(u(30, 60), u(8, 20))
        return m, img, (rotations_about_z(1, True) if solid else []), ([Z_AXIS] if solid else []), False
    if category in ("star", "hexagonal block", "cross-shaped block"):
        if category == "star":
            n, poly = 5, shapes.star_polygon(5, u(45, 75), u(18, 30))
        elif category == "hexagonal block":
            n, poly = 6, shapes.regular_polygon(6, u(35, 70))
        else:
            n, poly = 4, shapes.cross_polygon(u(80, 140), u(25, 45))
        m = shapes.extrude(poly, u(15, 45))
        return m, img, (rotations_about_z(n, True) if solid else []), [], False
    if category == "traffic cone":
        r, h = u(35, 60), u(100, 180)
        base = shapes.box(2.5 * r, 2.5 * r, 8.0, subdivisions=1)
        body = shapes.cone(r, h).transformed(np.eye(3), np.array([0.0, 0.0, 8.0]))
        base_tex = textures.solid(img[-1, 0])
        return shapes.merge([body, base]), textures.atlas([img, base_tex]), (rotations_about_z(4, False) if invariant else []), [], False
    if category == "mallet":
        rh, lh = u(20, 35), u(80, 130)
        head = shapes.cylinder(rh, lh, bevel=3.0).transformed(rot("y", np.pi / 2), np.array([-lh / 2, 0.0, rh]))
        rr, lr = u(8, 12), u(160, 260)
        handle = shapes.cylinder(rr, lr).transformed(rot("x", -np.pi / 2), np.array([0.0, rh * 0.5, rh]))
        handle_tex = textures.noise(np.array([170, 120, 70]), np.array([120, 80, 40]), rng)
        return shapes.merge([head, handle]), textures.atlas([img, handle_tex]), [], [], False
    raise ValueError(f"unknown category {category!r}")


def procedural_object(obj_id: int, rng: np.random.Generator, category: str | None = None,
                      shades: float = 0.0) -> SynthObject:
    """A random procedural object; ``category`` from :data:`CATEGORIES` (random when None); ``shades``: the
    probability that each texture colour is a darker, lighter or washed-out shade (:func:`textures.shade`)."""
    if category is None:
        category = str(rng.choice(list(CATEGORIES)))
    patterns, materials = CATEGORIES[category]
    tex = textures.random_object_texture(rng, patterns, shades)
    uvm, image, sym_d, sym_c, can_lie = _geometry(category, rng, tex)
    mesh = to_mesh(uvm, image, f"obj_{obj_id:06d}")
    return SynthObject(
        obj_id=obj_id, name=category, shape_word=SHAPE_WORDS[category], material=str(rng.choice(materials)),
        pattern=tex.pattern, mesh=mesh, source="procedural" if tex.source == "procedural" else f"procedural + {tex.source}",
        symmetries_discrete=sym_d, symmetries_continuous=sym_c, can_lie=can_lie,
    )
