"""Writes a tiny REAL275 (NOCS) layout fixture rendered with horyon's renderer."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from horyon.data.nocs import REAL275_INTRINSICS
from horyon.core.mesh import Mesh
from horyon.render.raycast import Renderer

MODELS = {
    # name: (NOCS class id, mesh in metres, NOCS scale folded into gt_RTs)
    "can_green_norm": (4, trimesh.creation.cylinder(radius=0.033, height=0.12, sections=32), 0.13),
    "mug_daniel_norm": (6, trimesh.creation.box(extents=(0.09, 0.1, 0.08)), 0.16),
}


def write_real275_fixture(root: Path, scenes: int = 2, images: int = 2, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    models_dir = root / "obj_models" / "real_test"
    models_dir.mkdir(parents=True)
    meshes_mm = {}
    for name, (_cls, tm, _s) in MODELS.items():
        v = np.asarray(tm.vertices)
        with open(models_dir / f"{name}.obj", "w") as fh:
            # the .obj holds normalised vertices; the metric ones are in _vertices.txt
            for x in v / np.linalg.norm(v.max(0) - v.min(0)):
                fh.write(f"v {x[0]:.6f} {x[1]:.6f} {x[2]:.6f}\n")
            for f in np.asarray(tm.faces) + 1:
                fh.write(f"f {f[0]} {f[1]} {f[2]}\n")
        np.savetxt(models_dir / f"{name}_vertices.txt", v, fmt="%.8f")
        meshes_mm[name] = Mesh(v * 1000.0, np.asarray(tm.faces))
    K = REAL275_INTRINSICS.K
    renderer = Renderer(REAL275_INTRINSICS.width, REAL275_INTRINSICS.height)
    gts_dir = root / "gts" / "real_test"
    gts_dir.mkdir(parents=True)
    names = list(MODELS)
    for scene in range(1, scenes + 1):
        sdir = root / "real_test" / f"scene_{scene}"
        sdir.mkdir(parents=True)
        for im in range(images):
            poses_mm, RTs = [], []
            for k, name in enumerate(names):
                R = Rotation.from_euler("xyz", rng.uniform(-0.6, 0.6, 3)).as_matrix()
                t_m = np.array([-0.08 + 0.16 * k, rng.uniform(-0.03, 0.03), rng.uniform(0.55, 0.7)])
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, t_m * 1000.0
                poses_mm.append(T)
                s = MODELS[name][2]
                RT = np.eye(4)
                RT[:3, :3], RT[:3, 3] = s * R, t_m
                RTs.append(RT)
            out = renderer.render([meshes_mm[n] for n in names], poses_mm, K)
            rgb = np.full((*out.depth.shape, 3), 90, np.uint8)
            mask = np.full(out.depth.shape, 255, np.uint8)
            for k in range(len(names)):
                sel = out.object_index == k
                rgb[sel] = (60 + 80 * k, 200 - 60 * k, 120)
                mask[sel] = k + 1
            depth = np.round(out.depth).astype(np.uint16)
            cv2.imwrite(str(sdir / f"{im:04d}_color.png"), rgb[..., ::-1])
            cv2.imwrite(str(sdir / f"{im:04d}_depth.png"), depth)
            cv2.imwrite(str(sdir / f"{im:04d}_mask.png"), mask)
            (sdir / f"{im:04d}_meta.txt").write_text(
                "".join(f"{k + 1} {MODELS[n][0]} {n}\n" for k, n in enumerate(names))
            )
            with open(gts_dir / f"results_real_test_scene_{scene}_{im:04d}.pkl", "wb") as fh:
                pickle.dump(
                    {"gt_RTs": np.stack(RTs), "gt_class_ids": np.array([MODELS[n][0] for n in names])}, fh
                )
    return root
