"""The triangle mesh value type (object models, synthetic scenes); loading and rendering live in
:mod:`horyon.render`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from horyon.errors import HoryonInputError


@dataclass
class Mesh:
    """Triangle mesh: ``vertices`` (V, 3) float, ``faces`` (F, 3) int; optional per-vertex colours (V, 3) uint8,
    per-corner UVs (F, 3, 2) float in [0, 1] and a texture image (H, W, 3) uint8."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    face_uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = "mesh"

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise HoryonInputError(f"mesh {self.name}: vertices must be (V,3) and faces (F,3)")

    @property
    def diameter(self) -> float:
        """Largest distance between two vertices (exact on the convex hull)."""
        from scipy.spatial import ConvexHull, distance

        pts = self.vertices
        try:
            pts = pts[ConvexHull(pts).vertices]
        except Exception:  # flat or tiny meshes: fall back to all vertices
            pass
        return float(distance.pdist(pts).max()) if len(pts) > 1 else 0.0
