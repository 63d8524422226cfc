"""One synthetic scene: targets and distractors on a textured support plane, lit by a random light,
seen from random cameras on a view hemisphere. World frame: z up, support plane z = 0, units mm."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from horyon.core.mesh import Mesh
from horyon.render.raycast import Renderer
from horyon.render.shading import Light, albedo_image, normal_image, shade, shadow_mask, view_rays
from horyon.synth import catalog, textures
from horyon.synth.catalog import SynthObject, rot
from horyon.synth.noise import DepthNoise, add_depth_noise

PLANE_SIZE_MM = 3000.0


@dataclass(frozen=True)
class SceneConfig:
    """Image size, intrinsics (fx = fy = ``focal_ratio`` · width, principal point at the centre),
    camera distances (mm), and scene contents."""

    width: int = 640
    height: int = 480
    focal_ratio: float = 0.895  # LM-O's camera: fx ≈ 572 px at 640 px
    distance_mm: tuple[float, float] = (300.0, 1500.0)
    elevation_deg: tuple[float, float] = (15.0, 80.0)
    distractors: tuple[int, int] = (1, 4)
    confusers: float = 0.0  # share of distractors that are a target's category (same shape word, other colours)
    shades: float = 0.0  # probability that an object colour (targets and distractors) is a dark/light/washed-out shade
    spread_mm: float = 220.0  # objects stand within this radius of the scene centre
    shadows: bool = True
    depth_noise: bool = False

    @property
    def K(self) -> np.ndarray:
        f = self.focal_ratio * self.width
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])


@dataclass
class Placed:
    obj: SynthObject
    T_m2w: np.ndarray  # 4×4, mm


@dataclass
class SceneLayout:
    targets: list[Placed]
    distractors: list[Placed]
    plane: Mesh
    background: np.ndarray  # (H, W, 3) uint8
    light_dir_world: np.ndarray  # (3,) unit, towards the light
    light_intensity: float
    ambient: float
    light_colour: tuple[float, float, float]

    @property
    def placed(self) -> list[Placed]:
        return self.targets + self.distractors


@dataclass
class ViewResult:
    """One rendered view. Depth in mm (float32, 0 = no surface); masks (n_targets, H, W) bool."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    T_w2c: np.ndarray
    poses_m2c: list[np.ndarray]
    masks: np.ndarray
    masks_visib: np.ndarray
    px_count_all: list[int]
    bbox_obj: list[list[int]]


def _plane(rng: np.random.Generator) -> Mesh:
    h = PLANE_SIZE_MM / 2
    verts = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    tex, tiles = textures.support_texture(rng)
    uvs = np.array([[0, 0], [tiles, 0], [tiles, tiles], [0, tiles]], dtype=np.float64)
    return Mesh(verts, faces, face_uvs=uvs[faces], texture=tex, name="support plane")


def resting_pose(obj: SynthObject, rng: np.random.Generator, xy: np.ndarray, lying: bool) -> np.ndarray:
    """4×4 model→world pose standing on z = 0 at ``xy`` (mm) with a random yaw (lying on its side if asked)."""
    R = rot("z", rng.uniform(0, 2 * np.pi))
    if lying:
        R = R @ rot("x", np.pi / 2)
    z_min = (obj.mesh.vertices @ R.T)[:, 2].min()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [xy[0], xy[1], -z_min]
    return T


def _footprint_mm(obj: SynthObject) -> float:
    return 0.5 * float(np.linalg.norm(obj.mesh.vertices[:, :2], axis=1).max() * 2)


def _distractor_category(targets: list[SynthObject], rng: np.random.Generator, confusers: float) -> str | None:
    """A target's procedural category with probability ``confusers`` (only the prompt's colour, pattern or
    material then tells the two apart), else None (a random category)."""
    if confusers <= 0.0:  # no draw: datasets made without confusers keep their random streams
        return None
    names = [t.name for t in targets if t.name in catalog.CATEGORIES]
    if not names or rng.random() >= confusers:
        return None
    return str(names[int(rng.integers(len(names)))])


def sample_layout(targets: list[SynthObject], rng: np.random.Generator, cfg: SceneConfig) -> SceneLayout:
    """Place the targets and a few random distractors without overlap; draw support, background and light."""
    n_distract = int(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1))
    distractors = [catalog.procedural_object(0, rng, _distractor_category(targets, rng, cfg.confusers), cfg.shades)
                   for _ in range(n_distract)]
    placed: list[Placed] = []
    circles: list[tuple[np.ndarray, float]] = []
    for k, obj in enumerate(targets + distractors):
        lying = obj.can_lie and rng.random() < 0.25
        radius = _footprint_mm(obj) if not lying else 0.5 * float(np.ptp(obj.mesh.vertices, axis=0).max())
        for attempt in range(60):
            spread = cfg.spread_mm * (1.0 + 0.5 * (attempt // 20))
            xy = rng.uniform(-spread, spread, 2)
            if all(np.linalg.norm(xy - c) > radius + r + 10.0 for c, r in circles):
                break
        else:
            if k >= len(targets):
                continue  # drop a distractor that does not fit
        circles.append((xy, radius))
        placed.append(Placed(obj, resting_pose(obj, rng, xy, lying)))
    el, az = np.radians(rng.uniform(25, 85)), rng.uniform(0, 2 * np.pi)
    light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return SceneLayout(
        targets=placed[: len(targets)], distractors=placed[len(targets):], plane=_plane(rng),
        background=textures.background_image(rng, cfg.width, cfg.height), light_dir_world=light,
        light_intensity=float(rng.uniform(0.55, 1.0)), ambient=float(rng.uniform(0.2, 0.45)),
        light_colour=tuple(float(c) for c in np.clip(1.0 + rng.normal(0, 0.06, 3), 0.85, 1.1)),
    )


def look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """4×4 world→camera pose (OpenCV axes: x right, y down, z forward) of a camera at ``eye`` facing ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = rot("z", roll_rad) @ np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def sample_camera(layout: SceneLayout, rng: np.random.Generator, cfg: SceneConfig) -> np.ndarray:
    """A world→camera pose on the view hemisphere around a random target, 0.3–1.5 m away."""
    anchor = layout.targets[int(rng.integers(len(layout.targets)))]
    centre = anchor.T_m2w[:3, 3] + rng.normal(0.0, 30.0, 3) * [1, 1, 0.3]
    d = rng.uniform(*cfg.distance_mm)
    el = np.radians(rng.uniform(*cfg.elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    eye = centre + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, centre, np.radians(rng.normal(0.0, 8.0)))


def _silhouette(mesh: Mesh, T_m2c: np.ndarray, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, int, list[int]]:
    """Full-image silhouette (H, W) bool of one mesh alone, its pixel count including the part outside the
    image, and its bbox [x, y, w, h] (BOP: w = x_max − x_min) in full-image pixels (may leave the image)."""
    v = mesh.vertices @ T_m2c[:3, :3].T + T_m2c[:3, 3]
    uv = (v[:, :2] / v[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    x0, y0 = np.floor(uv.min(0)).astype(int) - 1
    x1, y1 = np.ceil(uv.max(0)).astype(int) + 1
    x0, y0 = max(x0, -2 * width), max(y0, -2 * height)
    x1, y1 = min(x1, 3 * width), min(y1, 3 * height)
    full = np.zeros((height, width), bool)
    if x1 <= x0 or y1 <= y0:
        return full, 0, [-1, -1, -1, -1]
    Kc = K.copy()
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    crop = Renderer(x1 - x0, y1 - y0).render([mesh], [T_m2c], Kc).object_index >= 0
    ys, xs = np.nonzero(crop)
    if len(xs) == 0:
        return full, 0, [-1, -1, -1, -1]
    bbox = [int(xs.min() + x0), int(ys.min() + y0), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
    ix0, iy0 = max(x0, 0), max(y0, 0)
    ix1, iy1 = min(x1, width), min(y1, height)
    if ix1 > ix0 and iy1 > iy0:
        full[iy0:iy1, ix0:ix1] = crop[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
    return full, int(len(xs)), bbox


@lru_cache(maxsize=4)
def _rays(cfg: SceneConfig) -> np.ndarray:
    return view_rays(cfg.K, cfg.width, cfg.height)


def render_view(layout: SceneLayout, T_w2c: np.ndarray, cfg: SceneConfig, rng: np.random.Generator) -> ViewResult:
    """Render RGB, depth (mm; noisy if ``cfg.depth_noise``), full and visible masks of the targets."""
    K = cfg.K
    placed = layout.placed
    meshes = [p.obj.mesh for p in placed] + [layout.plane]
    poses = [T_w2c @ p.T_m2w for p in placed] + [T_w2c.copy()]
    out = Renderer(cfg.width, cfg.height).render(meshes, poses, K)
    rays = _rays(cfg)
    hit = out.object_index >= 0
    normals = normal_image(out, meshes, poses, rays, smooth=[p.obj.normals for p in placed] + [None])
    albedo = albedo_image(out, meshes)
    light = Light(tuple(T_w2c[:3, :3] @ layout.light_dir_world), layout.light_intensity, layout.ambient,
                  layout.light_colour)
    lit = None
    if cfg.shadows and hit.any():
        # shadow rays on every second pixel, upsampled: shadows are soft anyway (area-light look)
        sub = hit[::2, ::2]
        pts = rays[::2, ::2][sub] * out.depth[::2, ::2][sub][:, None]
        lit_small = np.ones(sub.shape, np.float32)
        lit_small[sub] = np.where(shadow_mask(meshes, poses, pts, normals[::2, ::2][sub], light), 0.0, 1.0)
        lit = cv2.GaussianBlur(cv2.resize(lit_small, (cfg.width, cfg.height), interpolation=cv2.INTER_LINEAR), (0, 0), 1.0)
    mats = [p.obj.material_params for p in placed] + [catalog.MATERIALS["plastic"]]
    spec_lut = np.array([m.specular for m in mats] + [0.0], np.float32) * np.float32(0.6)
    shin_lut = np.array([m.shininess for m in mats] + [1.0], np.float32)
    idx = np.where(hit, out.object_index, len(mats))
    img = shade(albedo, normals, rays, light, spec_lut[idx], shin_lut[idx], lit)
    bg = layout.background.astype(np.float32) / 255.0 * (0.5 + 0.5 * layout.light_intensity)
    img = np.where(hit[..., None], img, bg)
    img = cv2.GaussianBlur(img, (0, 0), 0.6) + np.float32(0.012) * rng.standard_normal(img.shape, dtype=np.float32)
    rgb = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)

    n_t = len(layout.targets)
    masks_visib = out.object_index[None] == np.arange(n_t)[:, None, None]
    masks = np.zeros_like(masks_visib)
    counts, boxes = [], []
    for k in range(n_t):
        masks[k], c, b = _silhouette(meshes[k], poses[k], K, cfg.width, cfg.height)
        counts.append(c)
        boxes.append(b)
    depth = out.depth
    if cfg.depth_noise:
        depth = add_depth_noise(depth, rng, DepthNoise())
    return ViewResult(rgb, depth, T_w2c, poses[:n_t], masks, masks_visib, counts, boxes)
