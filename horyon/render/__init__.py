"""The project's one renderer: Open3D ray casting (Embree) on the CPU."""

from horyon.core.mesh import Mesh
from horyon.render.raycast import RenderOutput, Renderer, load_mesh, render_depth

__all__ = ["Mesh", "RenderOutput", "Renderer", "load_mesh", "render_depth"]
