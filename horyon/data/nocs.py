"""REAL275 (NOCS real test set) behind the :class:`~horyon.data.base.PoseDataset` interface.

Files read, relative to the dataset root (the folder that holds the NOCS downloads):

- images: ``real_test/scene_N/XXXX_color.png`` (RGB), ``XXXX_depth.png`` (uint16, mm),
  ``XXXX_mask.png`` (8-bit instance ids, 0 or 255 = background), ``XXXX_meta.txt``
  (one line per instance: ``instance_id class_id model_name``). The image folder may also
  be ``real/test/`` (the NOCS download) or ``split/real_test/`` (the Oryon layout).
- ground truth: ``gts/real_test/results_real_test_scene_N_XXXX.pkl`` — a pickled dict (read with a
  restricted unpickler that rebuilds only numpy arrays and containers: a crafted file runs no code) whose
  ``gt_RTs`` (K, 4, 4) hold, for the K annotated instances in meta order, ``[s·R | t]`` with the
  object scale ``s`` folded into the rotation and ``t`` in metres. We divide the rotation by
  ``s`` and convert ``t`` to mm, so poses follow the BOP convention used everywhere else.
  When the pickle has ``gt_class_ids``, they are checked against the meta lines.
- models: ``obj_models/real_test/<model_name>.obj`` (faces; vertices too when no vertex file)
  and, when present, ``<model_name>_vertices.txt`` (one ``x y z`` line per vertex, metres), as
  the reference implementation reads them. Meshes are returned in mm.

Intrinsics are the published REAL275 ones (fx 591.0125, fy 590.16775, cx 322.525,
cy 244.11084; 640×480). Object ids are 1…N over the sorted model names; ``object_name(obj_id)``
gives the NOCS model name. ``models_info`` is generated: diameter (mm, exact over the convex
hull) and a continuous symmetry about the model's up axis (NOCS canonical frames are y-up)
for bottles, bowls and cans, as the reference implementation marks them.
NOCS has visible masks only: ``mask(..., visible=False)`` returns the same mask.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from horyon.data.base import Instance, ObjectInfo, PoseDataset
from horyon.errors import HoryonInputError
from horyon.geometry.crop import box_from_mask
from horyon.io.images import read_depth_m, read_rgb
from horyon.io.safe_pickle import load_data_pickle
from horyon.core.mesh import Mesh
from horyon.core.frame import Intrinsics, RGBDFrame

REAL275_INTRINSICS = Intrinsics(591.0125, 590.16775, 322.525, 244.11084, 640, 480)
NOCS_CLASSES = {1: "bottle", 2: "bowl", 3: "camera", 4: "can", 5: "laptop", 6: "mug"}
SYMMETRIC_CLASSES = ("bottle", "bowl", "can")
UP_AXIS = (0.0, 1.0, 0.0)
IMAGE_DIRS = ("real_test", "real/test", "split/real_test")


class Real275Dataset(PoseDataset):
    """Lazy reader of the REAL275 test set (see the module docstring for the files it reads)."""

    def __init__(self, root: str | Path, split: str = "real_test") -> None:
        self.root = Path(root)
        self.name = "real275"
        self.split = split
        self.image_root = self._find_image_root()
        self.gts_root = self.root / "gts" / split
        self.models_root = self.root / "obj_models" / split
        for what, path in (("ground-truth pickles", self.gts_root), ("object models", self.models_root)):
            if not path.is_dir():
                raise HoryonInputError(f"REAL275 at {self.root}: expected {what} in {path}")

    def _find_image_root(self) -> Path:
        for rel in IMAGE_DIRS:
            cand = self.root / rel
            if cand.is_dir() and any(cand.glob("scene_*")):
                return cand
        tried = ", ".join(str(self.root / r) for r in IMAGE_DIRS)
        raise HoryonInputError(f"REAL275 at {self.root}: no scene_N folders found in any of: {tried}")

    # --- scenes and images -------------------------------------------------------------
    def scene_ids(self) -> list[int]:
        ids = []
        for p in self.image_root.glob("scene_*"):
            m = re.fullmatch(r"scene_(\d+)", p.name)
            if m and p.is_dir():
                ids.append(int(m.group(1)))
        return sorted(ids)

    def _scene_dir(self, scene_id: int) -> Path:
        d = self.image_root / f"scene_{scene_id}"
        if not d.is_dir():
            raise HoryonInputError(f"REAL275: scene folder not found: {d}")
        return d

    def image_ids(self, scene_id: int) -> list[int]:
        return sorted(int(p.name[:4]) for p in self._scene_dir(scene_id).glob("[0-9][0-9][0-9][0-9]_color.png"))

    def _file(self, scene_id: int, im_id: int, suffix: str) -> Path:
        path = self._scene_dir(scene_id) / f"{im_id:04d}_{suffix}"
        if not path.is_file():
            raise HoryonInputError(f"REAL275: expected file {path}")
        return path

    def frame(self, scene_id: int, im_id: int) -> RGBDFrame:
        rgb = read_rgb(self._file(scene_id, im_id, "color.png"))
        depth = read_depth_m(self._file(scene_id, im_id, "depth.png"), 1.0)
        intr = REAL275_INTRINSICS
        if depth.shape != (intr.height, intr.width):
            intr = Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, depth.shape[1], depth.shape[0])
        return RGBDFrame(rgb, depth, intr, name=f"real275/scene_{scene_id}/{im_id:04d}")

    # --- annotations ---------------------------------------------------------------------
    def _meta(self, scene_id: int, im_id: int) -> list[tuple[int, int, str]]:
        path = self._file(scene_id, im_id, "meta.txt")
        rows = []
        for n, line in enumerate(path.read_text().splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) < 3:
                raise HoryonInputError(f"{path}:{n}: expected 'instance_id class_id model_name', got {line!r}")
            rows.append((int(parts[0]), int(parts[1]), parts[2]))
        return rows

    def _gt_RTs(self, scene_id: int, im_id: int) -> dict:
        path = self.gts_root / f"results_{self.split}_scene_{scene_id}_{im_id:04d}.pkl"
        if not path.is_file():
            raise HoryonInputError(f"REAL275: ground-truth pickle not found: {path}")
        return _load_pickle(str(path), path.stat().st_mtime)

    def _mask_ids(self, scene_id: int, im_id: int) -> np.ndarray:
        import cv2

        path = self._file(scene_id, im_id, "mask.png")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise HoryonInputError(f"REAL275: could not read mask {path}")
        return img[..., 2] if img.ndim == 3 else img

    def _annotated_meta(self, scene_id: int, im_id: int) -> list[tuple[int, int, str]]:
        """The meta.txt lines that have a ``gt_RTs`` entry, in order."""
        meta = self._meta(scene_id, im_id)
        n_gt = len(np.asarray(self._gt_RTs(scene_id, im_id)["gt_RTs"]).reshape(-1, 4, 4))
        if n_gt != len(meta):
            # NOCS annotates only instances present in the mask: keep those meta lines, in order.
            present = set(np.unique(self._mask_ids(scene_id, im_id)).tolist())
            meta = [m for m in meta if m[0] in present]
        if n_gt != len(meta):
            raise HoryonInputError(
                f"REAL275 scene {scene_id} image {im_id}: {n_gt} gt_RTs but {len(meta)} meta instances"
            )
        return meta

    def instances(self, scene_id: int, im_id: int) -> list[Instance]:
        meta = self._annotated_meta(scene_id, im_id)
        gt = self._gt_RTs(scene_id, im_id)
        RTs = np.asarray(gt["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
        class_ids = gt.get("gt_class_ids")
        if class_ids is not None and list(map(int, class_ids)) != [m[1] for m in meta]:
            raise HoryonInputError(
                f"REAL275 scene {scene_id} image {im_id}: gt_class_ids {list(class_ids)} do not match meta.txt"
            )
        ids = self._mask_ids(scene_id, im_id)
        out = []
        for k, ((inst_id, _cls, model_name), RT) in enumerate(zip(meta, RTs)):
            mask = ids == inst_id
            box = box_from_mask(mask)
            out.append(
                Instance(
                    scene_id=scene_id,
                    im_id=im_id,
                    inst=k,
                    obj_id=self._obj_id(model_name),
                    T_m2c_mm=nocs_rt_to_pose_mm(RT),
                    bbox_visib=box,
                    bbox_obj=box,
                    visib_fract=None,
                )
            )
        return out

    def mask(self, scene_id: int, im_id: int, inst: int, visible: bool = True) -> np.ndarray:
        meta = self._annotated_meta(scene_id, im_id)
        if not 0 <= inst < len(meta):
            raise HoryonInputError(f"REAL275 scene {scene_id} image {im_id}: no instance {inst}")
        return self._mask_ids(scene_id, im_id) == meta[inst][0]

    # --- objects -----------------------------------------------------------------------------
    def model_names(self) -> list[str]:
        return sorted(p.stem for p in self.models_root.glob("*.obj"))

    def _obj_id(self, model_name: str) -> int:
        names = self.model_names()
        if model_name not in names:
            raise HoryonInputError(f"REAL275: model {model_name!r} has no {self.models_root / (model_name + '.obj')}")
        return names.index(model_name) + 1

    def object_ids(self) -> list[int]:
        return list(range(1, len(self.model_names()) + 1))

    def object_name(self, obj_id: int) -> str:
        names = self.model_names()
        if not 1 <= obj_id <= len(names):
            raise HoryonInputError(f"REAL275: unknown obj_id {obj_id} (1..{len(names)})")
        return names[obj_id - 1]

    def object_class(self, obj_id: int) -> str:
        """NOCS category of the model (bottle, bowl, camera, can, laptop, mug) from its name."""
        name = self.object_name(obj_id)
        for cls in NOCS_CLASSES.values():
            if name.startswith(cls):
                return cls
        raise HoryonInputError(f"REAL275: cannot tell the category of model {name!r}")

    def model_mesh(self, obj_id: int, kind: str = "eval") -> Mesh:
        name = self.object_name(obj_id)
        return _load_nocs_mesh(str(self.models_root / f"{name}.obj"), str(self.models_root / f"{name}_vertices.txt"))

    def object_info(self, obj_id: int) -> ObjectInfo:
        mesh = self.model_mesh(obj_id)
        sym = ()
        if self.object_class(obj_id) in SYMMETRIC_CLASSES:
            sym = ({"axis": list(UP_AXIS), "offset": [0.0, 0.0, 0.0]},)
        return ObjectInfo(obj_id=obj_id, diameter_mm=mesh.diameter, symmetries_continuous=sym)

    def prompts(self) -> dict[int, dict[str, str]]:
        """Shipped REAL275 prompts keyed by this folder's obj_ids (:func:`~horyon.data.prompts.shipped_prompts`)."""
        from horyon.data.prompts import shipped_prompts

        by_name = shipped_prompts("real275") or {}
        out = {}
        for obj_id in self.object_ids():
            name = self.object_name(obj_id)
            if name in by_name:
                out[obj_id] = by_name[name]
        return out


def nocs_rt_to_pose_mm(RT: np.ndarray) -> np.ndarray:
    """NOCS ``[s·R | t (m)]`` → BOP-style 4×4 pose with unit-scale R and t in mm."""
    RT = np.asarray(RT, dtype=np.float64)
    s = np.cbrt(np.linalg.det(RT[:3, :3]))
    if not np.isfinite(s) or s <= 0:
        raise HoryonInputError(f"NOCS gt_RT has a non-positive scale (det = {np.linalg.det(RT[:3, :3])})")
    T = np.eye(4)
    T[:3, :3] = RT[:3, :3] / s
    T[:3, 3] = RT[:3, 3] * 1000.0
    return T


@lru_cache(maxsize=256)
def _load_pickle(path: str, mtime: float) -> dict:
    # The NOCS ground truth is only distributed as pickles: read as data, no code runs.
    data = load_data_pickle(path)
    if not isinstance(data, dict) or "gt_RTs" not in data:
        raise HoryonInputError(f"{path}: expected a dict with 'gt_RTs'")
    return data


@lru_cache(maxsize=64)
def _load_nocs_mesh(obj_path: str, vertices_path: str) -> Mesh:
    obj = Path(obj_path)
    if not obj.is_file():
        raise HoryonInputError(f"REAL275: model file not found: {obj}")
    verts, faces = [], []
    for line in obj.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                faces.append([idx[0], idx[k], idx[k + 1]])
    faces_arr = np.asarray(faces, dtype=np.int64) - 1
    vfile = Path(vertices_path)
    if vfile.is_file():
        verts = [[float(x) for x in ln.split()[:3]] for ln in vfile.read_text().splitlines() if ln.strip()]
    verts_arr = np.asarray(verts, dtype=np.float64) * 1000.0
    if len(verts_arr) == 0 or len(faces_arr) == 0:
        raise HoryonInputError(f"REAL275: model {obj} has no vertices or faces")
    if faces_arr.max() >= len(verts_arr):
        raise HoryonInputError(f"REAL275: {obj} faces index {faces_arr.max() + 1} vertices, {vfile} has {len(verts_arr)}")
    return Mesh(verts_arr, faces_arr, name=obj.stem)
