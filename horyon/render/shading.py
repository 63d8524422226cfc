"""Colour images on top of the ray caster (:mod:`horyon.render.raycast`): surface albedo from per-vertex
colours or UV textures, smooth normals, Lambert + Blinn-Phong lighting and ray-cast shadows.

Texture convention: ``u`` runs along the texture's columns (0 = left edge), ``v`` up its rows (0 = bottom
edge, OBJ/PLY convention), so texel row = (1 − v)·H. UVs outside [0, 1] tile the texture.
All geometry here is in the camera frame and the mesh unit (mm for BOP models).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from horyon.core.mesh import Mesh
from horyon.render.raycast import RenderOutput


@dataclass(frozen=True)
class Light:
    """One directional light plus ambient light. ``direction_cam`` points from the surface to the light."""

    direction_cam: tuple[float, float, float]
    intensity: float = 0.8
    ambient: float = 0.3
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Material:
    """Blinn-Phong specular strength (0..1) and exponent; diffuse colour comes from the albedo."""

    specular: float = 0.2
    shininess: float = 20.0


def sample_texture(texture: np.ndarray, uv: np.ndarray, wrap: bool) -> np.ndarray:
    """Bilinear texture lookup. texture (H, W, 3) uint8, uv (N, 2) → (N, 3) float32 in [0, 1].

    ``wrap`` tiles the texture (UVs outside [0, 1]); otherwise edge texels repeat.
    """
    import cv2

    h, w = texture.shape[:2]
    uv = np.asarray(uv, np.float32)
    n = len(uv)
    if n == 0:
        return np.zeros((0, 3), np.float32)
    cols = 1024  # OpenCV maps are images: keep both sides well below its 32767 limit
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = uv[:, 0] * np.float32(w) - np.float32(0.5)
    my[:n] = (np.float32(1.0) - uv[:, 1]) * np.float32(h) - np.float32(0.5)
    if wrap:  # OpenCV's BORDER_WRAP only reaches one texture width beyond the edge
        mx[:n] = np.mod(mx[:n] + 0.5, w) - 0.5
        my[:n] = np.mod(my[:n] + 0.5, h) - 0.5
    out = cv2.remap(texture, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n].astype(np.float32) * np.float32(1.0 / 255.0)


def _interpolate(w: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(N, 3) weights × (N, 3, C) corner values → (N, C) float32."""
    c = corners.astype(np.float32, copy=False)
    return w[:, :1] * c[:, 0] + w[:, 1:2] * c[:, 1] + w[:, 2:3] * c[:, 2]


def surface_hits(out: RenderOutput, n_meshes: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per mesh: (flat pixel indices (N,), hit faces (N,), barycentric weights of vertices 0, 1, 2 (N, 3)
    float32). Cached in ``out.extra`` so albedo and normals share the work."""
    cached = out.extra.get("surface_hits")
    if cached is not None and len(cached) >= n_meshes:
        return cached
    obj = out.object_index.ravel()
    face = out.face_index.ravel()
    bary = out.barycentric.reshape(-1, 2)
    groups = []
    for i in range(n_meshes):
        idx = np.flatnonzero(obj == i)
        b = bary[idx]
        w = np.empty((len(idx), 3), np.float32)
        w[:, 1:] = b
        w[:, 0] = 1.0 - b[:, 0] - b[:, 1]
        groups.append((idx, face[idx], w))
    out.extra["surface_hits"] = groups
    return groups


def albedo_image(out: RenderOutput, meshes: list[Mesh], default: float = 0.7) -> np.ndarray:
    """(H, W, 3) float32 surface colour in [0, 1] of the first hit (0 where nothing is hit).

    Uses the mesh's UV texture when it has one, else its per-vertex colours, else grey ``default``.
    """
    img = np.zeros((out.depth.size, 3), np.float32)
    for mesh, (idx, f, w) in zip(meshes, surface_hits(out, len(meshes))):
        if len(idx) == 0:
            continue
        if mesh.texture is not None and mesh.face_uvs is not None:
            uv = _interpolate(w, mesh.face_uvs[f])
            wrap = bool(mesh.face_uvs.max() > 1.0 + 1e-6 or mesh.face_uvs.min() < -1e-6)
            img[idx] = sample_texture(mesh.texture, uv, wrap)
        elif mesh.vertex_colors is not None:
            img[idx] = _interpolate(w, mesh.vertex_colors[mesh.faces[f]]) * np.float32(1.0 / 255.0)
        else:
            img[idx] = default
    return img.reshape(out.depth.shape + (3,))


def corner_normals(vertices: np.ndarray, faces: np.ndarray, max_angle_deg: float = 40.0,
                   weld_tol: float = 1e-4) -> np.ndarray:
    """(F, 3, 3) unit normals per face corner, smoothed over the faces that meet at the corner's position
    (vertices welded within ``weld_tol``) and bend by less than ``max_angle_deg`` (auto-smooth)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    unit_n = area_n / np.maximum(np.linalg.norm(area_n, axis=1, keepdims=True), 1e-12)
    _, vid = np.unique(np.round(v / weld_tol).astype(np.int64), axis=0, return_inverse=True)
    corner_v = vid.reshape(-1)[f].ravel()
    corner_f = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(corner_v, kind="stable")
    cv, cf = corner_v[order], corner_f[order]
    counts = np.bincount(cv)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    reps = counts[cv]
    corner = np.repeat(np.arange(len(cv)), reps)
    within = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    other = cf[starts[cv][corner] + within]
    own = cf[corner]
    ok = np.einsum("ij,ij->i", unit_n[own], unit_n[other]) >= np.cos(np.radians(max_angle_deg))
    acc = np.stack([np.bincount(corner[ok], weights=area_n[other[ok], k], minlength=len(cv)) for k in range(3)], 1)
    result = np.empty_like(acc)
    result[order] = acc
    norm = np.linalg.norm(result, axis=1, keepdims=True)
    fallback = np.repeat(unit_n, 3, axis=0)
    result = np.where(norm > 1e-12, result / np.maximum(norm, 1e-12), fallback)
    return result.reshape(len(f), 3, 3)


def view_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) ray directions with z = 1 through the pixel centres (u + 0.5, v + 0.5)."""
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    pix = np.stack([u, v, np.ones_like(u)], -1)
    return (pix @ Kinv.T).astype(np.float32)


def normal_image(out: RenderOutput, meshes: list[Mesh], poses: list[np.ndarray], rays: np.ndarray,
                 smooth: list[np.ndarray | None] | None = None) -> np.ndarray:
    """(H, W, 3) float32 unit camera-frame normals facing the camera; ``smooth[i]`` are mesh i's corner
    normals (F, 3, 3) in the model frame (None: the renderer's flat face normals)."""
    normals = out.normals_cam.reshape(-1, 3).copy()
    if smooth is not None:
        for cn, T, (idx, f, w) in zip(smooth, poses, surface_hits(out, len(meshes))):
            if cn is None or len(idx) == 0:
                continue
            n_cam = _interpolate(w, cn[f]) @ np.asarray(T, np.float32)[:3, :3].T
            normals[idx] = n_cam / np.maximum(np.linalg.norm(n_cam, axis=1, keepdims=True), 1e-12)
    normals = normals.reshape(out.normals_cam.shape)
    facing = np.einsum("hwc,hwc->hw", normals, rays) > 0  # normal points away from the camera
    normals[facing] *= -1.0
    return normals


def shadow_mask(meshes: list[Mesh], poses: list[np.ndarray], points_cam: np.ndarray, normals_cam: np.ndarray,
                light: Light, offset: float = 1.0) -> np.ndarray:
    """(N,) bool: which surface points (N, 3) see no light because a mesh blocks the light direction.
    ``offset`` (mesh unit) lifts the ray origins off their surface."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for mesh, T in zip(meshes, poses):
        T = np.asarray(T, np.float64)
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3d.core.Tensor((mesh.vertices @ T[:3, :3].T + T[:3, 3]).astype(np.float32))
        tm.triangle.indices = o3d.core.Tensor(mesh.faces.astype(np.int32))
        scene.add_triangles(tm)
    d = np.broadcast_to(np.asarray(light.direction_cam, np.float32), points_cam.shape)
    rays = np.concatenate([points_cam + offset * normals_cam, d], axis=1).astype(np.float32)
    return scene.test_occlusions(o3d.core.Tensor(rays)).numpy().astype(bool)


def shade(albedo: np.ndarray, normals_cam: np.ndarray, rays: np.ndarray, light: Light,
          specular: np.ndarray, shininess: np.ndarray, lit: np.ndarray | None = None) -> np.ndarray:
    """Blinn-Phong image (H, W, 3) float32 in [0, 1].

    albedo (H, W, 3) [0, 1]; normals_cam / rays (H, W, 3); specular, shininess (H, W) per-pixel material;
    lit (H, W) float in [0, 1] (1 = the light reaches the point, 0 = in shadow; default all lit).
    """
    l_dir = np.asarray(light.direction_cam, np.float32)
    l_dir = l_dir / np.linalg.norm(l_dir)
    ndotl = np.clip(normals_cam @ l_dir, 0.0, None)
    lit = np.ones(albedo.shape[:2], np.float32) if lit is None else lit.astype(np.float32, copy=False)
    colour = np.asarray(light.colour, np.float32)
    img = (np.float32(light.ambient) + np.float32(light.intensity) * ndotl * lit)[..., None] * albedo * colour
    shiny = np.flatnonzero((specular.ravel() > 0) & (ndotl.ravel() > 0))  # highlights only where they can be
    if len(shiny):
        n = normals_cam.reshape(-1, 3)[shiny]
        view = -rays.reshape(-1, 3)[shiny]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        half = view + l_dir
        half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-6)
        ndoth = np.clip(np.einsum("nc,nc->n", n, half), 0.0, None)
        spec = light.intensity * lit.ravel()[shiny] * specular.ravel()[shiny] * np.power(ndoth, shininess.ravel()[shiny])
        flat = img.reshape(-1, 3)
        flat[shiny] += spec[:, None].astype(np.float32) * colour
    return np.clip(img, 0.0, 1.0).astype(np.float32)
