"""Ray-cast rendering of triangle meshes with Open3D's ``RaycastingScene``.

Rays pass through pixel centres ``(u + 0.5, v + 0.5)`` (BOP's convention); with
``create_rays_pinhole`` the ray directions have z = 1, so ``t_hit`` is z-depth.
Units follow the mesh: BOP models are in mm, so depth comes out in mm unless the
caller converts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from horyon.core.mesh import Mesh
from horyon.errors import HoryonInputError


@lru_cache(maxsize=64)
def _load_mesh_cached(path: str, mtime: float) -> Mesh:
    import trimesh

    loaded = trimesh.load(path, process=False, force="mesh")
    colors = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        colors = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
    return Mesh(np.asarray(loaded.vertices), np.asarray(loaded.faces), vertex_colors=colors, name=Path(path).stem)


def load_mesh(path: str | Path) -> Mesh:
    """Load a PLY/OBJ/... mesh (cached per path and modification time)."""
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"mesh file not found: {path}")
    try:
        mesh = _load_mesh_cached(str(path.resolve()), path.stat().st_mtime)
    except Exception as exc:  # trimesh raises many types for a file it cannot read (ValueError, KeyError, ...)
        raise HoryonInputError(f"{path}: not a mesh file trimesh can read (PLY, OBJ, STL, ...): {exc}") from exc
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise HoryonInputError(f"{path}: the mesh has no faces (expected a triangle mesh in mm)")
    return mesh


@dataclass
class RenderOutput:
    """Per-pixel results of one render. ``depth`` is z-depth in the mesh unit (0 = background)."""

    depth: np.ndarray  # (H, W) float32
    object_index: np.ndarray  # (H, W) int32, index into the rendered meshes, -1 = background
    face_index: np.ndarray  # (H, W) int64, face of that mesh, -1 = background
    barycentric: np.ndarray  # (H, W, 2) float32, Open3D's primitive_uvs (weights of vertices 1 and 2)
    normals_cam: np.ndarray  # (H, W, 3) float32, unit face normals in the camera frame
    extra: dict = field(default_factory=dict)


class Renderer:
    """Renders a set of posed meshes from one pinhole camera.

    Usage: ``Renderer(width, height).render(meshes, poses, K)`` with 4×4 model-to-camera poses
    (translation in the mesh unit).
    """

    def __init__(self, width: int, height: int) -> None:
        self.width = int(width)
        self.height = int(height)

    def render(self, meshes: list[Mesh], poses: list[np.ndarray], K: np.ndarray) -> RenderOutput:
        import open3d as o3d

        if len(meshes) != len(poses):
            raise HoryonInputError(f"render: {len(meshes)} meshes but {len(poses)} poses")
        scene = o3d.t.geometry.RaycastingScene()
        geom_to_obj: dict[int, int] = {}
        normals_world = []
        for i, (mesh, T) in enumerate(zip(meshes, poses)):
            T = np.asarray(T, dtype=np.float64)
            v_cam = mesh.vertices @ T[:3, :3].T + T[:3, 3]
            tm = o3d.t.geometry.TriangleMesh()
            tm.vertex.positions = o3d.core.Tensor(v_cam.astype(np.float32))
            tm.triangle.indices = o3d.core.Tensor(mesh.faces.astype(np.int32))
            gid = scene.add_triangles(tm)
            geom_to_obj[int(gid)] = i
            normals_world.append(_face_normals(v_cam, mesh.faces))
        K = np.asarray(K, dtype=np.float64)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            intrinsic_matrix=o3d.core.Tensor(K),
            extrinsic_matrix=o3d.core.Tensor(np.eye(4)),
            width_px=self.width,
            height_px=self.height,
        )
        ans = scene.cast_rays(rays)
        t_hit = ans["t_hit"].numpy()
        hit = np.isfinite(t_hit)
        depth = np.where(hit, t_hit, 0.0).astype(np.float32)
        gids = ans["geometry_ids"].numpy().astype(np.int64)
        invalid = o3d.t.geometry.RaycastingScene.INVALID_ID
        lut = np.full(max(geom_to_obj) + 2 if geom_to_obj else 1, -1, dtype=np.int32)
        for g, o in geom_to_obj.items():
            lut[g] = o
        obj = np.where(hit & (gids != invalid), lut[np.where(gids == invalid, len(lut) - 1, gids)], -1).astype(np.int32)
        face = np.where(obj >= 0, ans["primitive_ids"].numpy().astype(np.int64), -1)
        bary = ans["primitive_uvs"].numpy().astype(np.float32)
        normals = np.zeros((self.height, self.width, 3), dtype=np.float32)
        for i, n in enumerate(normals_world):
            sel = obj == i
            if sel.any():
                normals[sel] = n[face[sel]]
        return RenderOutput(depth=depth, object_index=obj, face_index=face, barycentric=bary, normals_cam=normals)

    def render_depth(self, mesh: Mesh, pose: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(H, W) float32 z-depth of one mesh (mesh unit, 0 = background)."""
        return self.render([mesh], [pose], K).depth


def render_depth(mesh: Mesh, pose: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Convenience: z-depth of one posed mesh, (H, W) float32 in the mesh unit."""
    return Renderer(width, height).render_depth(mesh, pose, K)


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(norm, 1e-12)).astype(np.float32)
