"""Depth of one mesh at many poses from a ray-casting scene built once, in the model frame.

Instead of moving the mesh into the camera frame for every pose, the camera rays are moved
into the model frame: for a model→camera pose ``x_c = A x_m + t`` (``A`` as stored, possibly
slightly non-orthonormal), a ray ``λ·d`` with ``d = K⁻¹ (u + 0.5, v + 0.5, 1)`` (z = 1) becomes
``o + λ·A⁻¹d`` with ``o = -A⁻¹ t``. Affine maps keep the ray parameter, so ``t_hit`` is the
camera z-depth exactly. Rays pass through pixel centres, as in :mod:`horyon.render.raycast`.
"""

from __future__ import annotations

import numpy as np

from horyon.errors import HoryonInputError
from horyon.core.mesh import Mesh


class ModelFrameScene:
    """A mesh (model frame, mesh unit) ready to be ray cast at any pose.

    Usage: ``scene = ModelFrameScene(mesh)``; ``box = scene.image_box(T, K, w, h)``;
    ``depth = scene.depth_in_box(T, K, box)``.
    """

    def __init__(self, mesh: Mesh) -> None:
        import open3d as o3d

        self.mesh = mesh
        self._o3d = o3d
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32))
        tm.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.int32))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(tm)
        self.hull_points = _hull_points(mesh.vertices)

    def __getstate__(self) -> dict:  # Open3D scenes do not pickle: rebuild from the mesh (for worker processes)
        return {"mesh": self.mesh}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["mesh"])

    def image_box(self, T_m2c: np.ndarray, K: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
        """Pixel window ``(u0, v0, u1, v1)`` (half-open, clipped) holding every pixel the mesh can cover.

        Conservative: the silhouette lies in the projection of the mesh's convex hull (a pinhole camera
        maps segments in front of it to segments, and the pose is affine). If a hull point is not in
        front of the camera, the whole image. An empty window has ``u1 <= u0`` or ``v1 <= v0``.
        """
        T = np.asarray(T_m2c, dtype=np.float64)
        pc = self.hull_points @ T[:3, :3].T + T[:3, 3]
        if np.any(pc[:, 2] <= 1e-9):
            return 0, 0, int(width), int(height)
        uvw = pc @ np.asarray(K, dtype=np.float64).T
        uv = uvw[:, :2] / uvw[:, 2:3]
        # Pixel u is sampled at u + 0.5; one pixel of margin against rounding.
        u0 = int(np.floor(uv[:, 0].min() - 0.5)) - 1
        v0 = int(np.floor(uv[:, 1].min() - 0.5)) - 1
        u1 = int(np.ceil(uv[:, 0].max() - 0.5)) + 2
        v1 = int(np.ceil(uv[:, 1].max() - 0.5)) + 2
        return max(u0, 0), max(v0, 0), min(u1, int(width)), min(v1, int(height))

    def depth_in_box(self, T_m2c: np.ndarray, K: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """z-depth (mesh unit, 0 = no hit) of the pixels ``v0 ≤ v < v1, u0 ≤ u < u1``: (v1-v0, u1-u0) float32."""
        u0, v0, u1, v1 = (int(b) for b in box)
        w, h = max(u1 - u0, 0), max(v1 - v0, 0)
        if w == 0 or h == 0:
            return np.zeros((h, w), dtype=np.float32)
        T = np.asarray(T_m2c, dtype=np.float64)
        if T.shape != (4, 4):
            raise HoryonInputError(f"depth_in_box: pose must be 4x4, got {T.shape}")
        try:
            A_inv = np.linalg.inv(T[:3, :3])
        except np.linalg.LinAlgError:
            raise HoryonInputError("depth_in_box: the pose's 3x3 part is singular (not a rotation)") from None
        origin = -A_inv @ T[:3, 3]
        # Model-frame direction of the ray through pixel centre (u + 0.5, v + 0.5): A⁻¹ K⁻¹ (u + 0.5, v + 0.5, 1).
        M = A_inv @ np.linalg.inv(np.asarray(K, dtype=np.float64))
        us = np.arange(u0, u1, dtype=np.float64) + 0.5
        vs = np.arange(v0, v1, dtype=np.float64) + 0.5
        rays = np.empty((h, w, 6), dtype=np.float32)
        rays[..., :3] = origin
        rays[..., 3:] = us[None, :, None] * M[:, 0] + vs[:, None, None] * M[:, 1] + M[:, 2]
        rays = rays.reshape(-1, 6)
        t_hit = self._scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()
        return np.where(np.isfinite(t_hit), t_hit, 0.0).astype(np.float32).reshape(h, w)

    def render_depth(self, T_m2c: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """Full (height, width) float32 z-depth image (0 = background); renders only the object's window."""
        depth = np.zeros((int(height), int(width)), dtype=np.float32)
        u0, v0, u1, v1 = self.image_box(T_m2c, K, width, height)
        if u1 > u0 and v1 > v0:
            depth[v0:v1, u0:u1] = self.depth_in_box(T_m2c, K, (u0, v0, u1, v1))
        return depth


def _hull_points(vertices: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (their projections bound the silhouette); the bounding-box corners if flat."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return np.ascontiguousarray(vertices[ConvexHull(vertices).vertices], dtype=np.float64)
    except (QhullError, ValueError):
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
