"""Writing BOP-format files: PLY models (mm, vertex colours + texture coordinates), JSON tables, images."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from horyon.io.images import atomic_write_bytes, atomic_write_text, write_png
from horyon.core.mesh import Mesh


def ply_bytes(mesh: Mesh, with_uv: bool = False, texture_file: str | None = None) -> bytes:
    """Binary little-endian PLY: vertex x, y, z (float32, mesh unit), red, green, blue (uchar) and, with
    ``with_uv``, per-vertex texture_u, texture_v; faces as uchar-counted int32 index lists.
    ``texture_file`` adds BOP's ``comment TextureFile`` line. (trimesh, hence ``load_mesh``, drops the
    vertex colours of a PLY that has UVs, so datasets are written without them.)"""
    v = mesh.vertices.astype(np.float32)
    n = len(v)
    colours = mesh.vertex_colors if mesh.vertex_colors is not None else np.full((n, 3), 180, np.uint8)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    uv = None
    if with_uv and mesh.face_uvs is not None:
        uv = np.zeros((n, 2), np.float32)
        uv[mesh.faces.ravel()] = mesh.face_uvs.reshape(-1, 2)
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
    vert = np.empty(n, dtype=fields)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    vert["red"], vert["green"], vert["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    if uv is not None:
        vert["texture_u"], vert["texture_v"] = uv[:, 0], uv[:, 1]
    face = np.empty(len(mesh.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = mesh.faces.astype(np.int32)
    type_names = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0"]
    if texture_file:
        header.append(f"comment TextureFile {texture_file}")
    header.append(f"element vertex {n}")
    header += [f"property {type_names[t]} {name}" for name, t in fields]
    header += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def write_json(path: Path, data, compact_lists: bool = True) -> None:
    """Atomic JSON with one top-level key per line (BOP style) and numbers kept short."""
    if compact_lists and isinstance(data, dict):
        body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(v)}" for k, v in data.items())
        atomic_write_text(path, "{\n" + body + "\n}\n")
    else:
        atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def write_mask(path: Path, mask: np.ndarray) -> None:
    """uint8 0/255 PNG."""
    write_png(path, mask.astype(np.uint8) * 255)


def write_depth_mm(path: Path, depth_mm: np.ndarray) -> None:
    """uint16 PNG of depth rounded to mm (depth_scale 1.0); depths beyond 65.535 m become 0."""
    d = np.round(depth_mm)
    d[(d < 0) | (d > 65535)] = 0
    write_png(path, d.astype(np.uint16))


def bbox_of(mask: np.ndarray) -> list[int]:
    """BOP bbox [x, y, w, h] with w = x_max − x_min (as BOP stores it); [-1, -1, -1, -1] when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def write_bytes(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)
