"""Reader for any dataset in the BOP layout (https://bop.felk.cvut.cz/datasets/).

Layout read here (``split`` is a folder name: ``test``, ``val``, ``train_pbr``, ...)::

    ROOT/models_eval/ or ROOT/models/      obj_{id:06d}.ply + models_info.json (mm)
    ROOT/prompts.json                      obj_id → {name, standard, generic, no_name, misleading}
    ROOT/SPLIT/{scene:06d}/scene_camera.json   per image: cam_K (row-major 3×3), depth_scale
    ROOT/SPLIT/{scene:06d}/scene_gt.json       per image: [{cam_R_m2c, cam_t_m2c (mm), obj_id}, ...]
    ROOT/SPLIT/{scene:06d}/scene_gt_info.json  per image: [{bbox_obj, bbox_visib, visib_fract, ...}, ...] (optional)
    ROOT/SPLIT/{scene:06d}/rgb/{im:06d}.png|jpg, depth/{im:06d}.png
    ROOT/SPLIT/{scene:06d}/mask/ and mask_visib/{im:06d}_{inst:06d}.png

Everything is lazy: a scene's JSON files are parsed (once) when first asked for,
images when a frame or mask is requested. Poses are applied exactly as stored
(no re-orthonormalisation; some BOP rotations are slightly non-orthonormal).
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np

from horyon.data.base import Instance, ObjectInfo, PoseDataset
from horyon.errors import HoryonInputError
from horyon.io.images import read_depth_m, read_mask, read_rgb
from horyon.core.mesh import Mesh
from horyon.render.raycast import load_mesh
from horyon.core.frame import Intrinsics, RGBDFrame

MODEL_FOLDERS = {"eval": ("models_eval", "models"), "full": ("models", "models_eval")}
RGB_FOLDERS = ("rgb", "gray")
RGB_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise HoryonInputError(f"BOP dataset: missing {path} ({what})")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise HoryonInputError(f"BOP dataset: {path} is not valid JSON ({what}): {exc}") from exc


def _box(value) -> tuple[int, int, int, int] | None:
    if value is None:
        return None
    x, y, w, h = (int(v) for v in value)
    return (x, y, w, h) if w > 0 and h > 0 else None


def pose_from_bop(gt: dict, where: str) -> np.ndarray:
    """4×4 float64 model→camera pose (translation mm) from a ``scene_gt`` entry, exactly as stored."""
    try:
        R = np.asarray(gt["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
        t = np.asarray(gt["cam_t_m2c"], dtype=np.float64).reshape(3)
    except (KeyError, ValueError) as exc:
        raise HoryonInputError(f"{where}: expected cam_R_m2c (9 values) and cam_t_m2c (3 values, mm): {exc}") from exc
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


class _Scene:
    """One scene folder; its JSON files parse on first access and stay cached."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    @cached_property
    def camera(self) -> dict[int, dict]:
        data = _read_json(self.folder / "scene_camera.json", "per-image cam_K and depth_scale")
        return {int(k): v for k, v in data.items()}

    @cached_property
    def gt(self) -> dict[int, list[dict]]:
        data = _read_json(self.folder / "scene_gt.json", "per-image cam_R_m2c, cam_t_m2c (mm), obj_id")
        return {int(k): v for k, v in data.items()}

    @cached_property
    def gt_info(self) -> dict[int, list[dict]] | None:
        path = self.folder / "scene_gt_info.json"
        if not path.is_file():
            return None
        return {int(k): v for k, v in _read_json(path, "bbox_visib, visib_fract").items()}


class BopDataset(PoseDataset):
    """A BOP-format dataset split (``test``, ``train_pbr``, ...) behind :class:`PoseDataset`.

    ``models`` picks the folder for ``model_mesh(kind="eval")`` and ``object_info`` (default
    ``models_eval``, falling back to ``models``); ``prompts_path`` overrides ``ROOT/prompts.json``.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        models: str = "models_eval",
        prompts_path: str | Path | None = None,
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.models = models
        self.name = self.root.name
        self._prompts_path = Path(prompts_path) if prompts_path is not None else self.root / "prompts.json"
        if not self.root.is_dir():
            raise HoryonInputError(f"BOP dataset: folder not found: {self.root}")
        self.split_dir = self.root / split
        if not self.split_dir.is_dir():
            found = sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("models"))
            raise HoryonInputError(
                f"BOP dataset: split folder not found: {self.split_dir} (--split {split!r}; folders here: {found})"
            )
        self._scenes: dict[int, _Scene] = {}

    def __repr__(self) -> str:
        return f"BopDataset(root={str(self.root)!r}, split={self.split!r}, models={self.models!r})"

    # --- scenes and annotations -------------------------------------------------------------

    @cached_property
    def _scene_ids(self) -> list[int]:
        ids = sorted(int(p.name) for p in self.split_dir.iterdir() if p.is_dir() and p.name.isdigit())
        if not ids:
            raise HoryonInputError(f"BOP dataset: no scene folders (e.g. 000001/) in {self.split_dir}")
        return ids

    def scene_ids(self) -> list[int]:
        return list(self._scene_ids)

    def _scene(self, scene_id: int) -> _Scene:
        scene = self._scenes.get(scene_id)
        if scene is None:
            if scene_id not in self._scene_ids:
                raise HoryonInputError(f"BOP dataset: scene {scene_id} not in {self.split_dir} (have {self._scene_ids})")
            scene = self._scenes[scene_id] = _Scene(self.split_dir / f"{scene_id:06d}")
        return scene

    def scene_dir(self, scene_id: int) -> Path:
        return self._scene(scene_id).folder

    def image_ids(self, scene_id: int) -> list[int]:
        return sorted(self._scene(scene_id).gt)

    def _gt_list(self, scene_id: int, im_id: int) -> list[dict]:
        gt = self._scene(scene_id).gt
        if im_id not in gt:
            raise HoryonInputError(f"BOP dataset: image {im_id} not in {self.scene_dir(scene_id) / 'scene_gt.json'}")
        return gt[im_id]

    def instances(self, scene_id: int, im_id: int) -> list[Instance]:
        gts = self._gt_list(scene_id, im_id)
        info = self._scene(scene_id).gt_info
        infos = info.get(im_id) if info is not None else None
        where = f"{self.scene_dir(scene_id) / 'scene_gt.json'} image {im_id}"
        if infos is not None and len(infos) != len(gts):
            raise HoryonInputError(
                f"{self.scene_dir(scene_id) / 'scene_gt_info.json'} image {im_id}: {len(infos)} entries "
                f"but scene_gt.json has {len(gts)}; they must list the same instances"
            )
        out = []
        for k, gt in enumerate(gts):
            extra = infos[k] if infos is not None else {}
            vf = extra.get("visib_fract")
            out.append(
                Instance(
                    scene_id=scene_id,
                    im_id=im_id,
                    inst=k,
                    obj_id=int(gt["obj_id"]),
                    T_m2c_mm=pose_from_bop(gt, f"{where} instance {k}"),
                    bbox_visib=_box(extra.get("bbox_visib")),
                    bbox_obj=_box(extra.get("bbox_obj")),
                    visib_fract=None if vf is None else float(vf),
                )
            )
        return out

    def instance(self, scene_id: int, im_id: int, inst: int) -> Instance:
        insts = self.instances(scene_id, im_id)
        if not 0 <= inst < len(insts):
            raise HoryonInputError(
                f"BOP dataset: scene {scene_id} image {im_id} has {len(insts)} instances, no instance {inst}"
            )
        return insts[inst]

    # --- images ---------------------------------------------------------------------------------

    def intrinsics(self, scene_id: int, im_id: int, width: int, height: int) -> Intrinsics:
        cam = self._camera_entry(scene_id, im_id)
        if "cam_K" not in cam:
            raise HoryonInputError(f"{self.scene_dir(scene_id) / 'scene_camera.json'} image {im_id}: no cam_K")
        return Intrinsics.from_bop_cam_K(cam["cam_K"], width, height)

    def depth_scale_mm(self, scene_id: int, im_id: int) -> float:
        """Millimetres per raw depth unit (BOP ``depth_scale``; 1.0 when the file omits it)."""
        return float(self._camera_entry(scene_id, im_id).get("depth_scale", 1.0))

    def _camera_entry(self, scene_id: int, im_id: int) -> dict:
        cams = self._scene(scene_id).camera
        if im_id not in cams:
            raise HoryonInputError(f"BOP dataset: image {im_id} not in {self.scene_dir(scene_id) / 'scene_camera.json'}")
        return cams[im_id]

    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        folder = self.scene_dir(scene_id)
        for sub in RGB_FOLDERS:
            for ext in RGB_EXTENSIONS:
                path = folder / sub / f"{im_id:06d}{ext}"
                if path.is_file():
                    return path
        raise HoryonInputError(
            f"BOP dataset: no colour image for image {im_id}: expected {folder / 'rgb' / f'{im_id:06d}'}.png or .jpg"
        )

    def depth_path(self, scene_id: int, im_id: int) -> Path:
        path = self.scene_dir(scene_id) / "depth" / f"{im_id:06d}.png"
        if not path.is_file():
            raise HoryonInputError(f"BOP dataset: missing depth image {path} (16-bit PNG, raw × depth_scale = mm)")
        return path

    def depth_m(self, scene_id: int, im_id: int) -> np.ndarray:
        """(H, W) float32 depth in metres: raw × depth_scale / 1000."""
        return read_depth_m(self.depth_path(scene_id, im_id), self.depth_scale_mm(scene_id, im_id))

    def depth_mm(self, scene_id: int, im_id: int) -> np.ndarray:
        """(H, W) float64 depth in millimetres, raw × depth_scale exactly (what BOP's VSD reads)."""
        import cv2

        path = self.depth_path(scene_id, im_id)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2:
            raise HoryonInputError(f"{path}: expected a single-channel 16-bit depth PNG")
        return raw.astype(np.float64) * self.depth_scale_mm(scene_id, im_id)

    def frame(self, scene_id: int, im_id: int) -> RGBDFrame:
        rgb = read_rgb(self.rgb_path(scene_id, im_id))
        depth = self.depth_m(scene_id, im_id)
        h, w = depth.shape
        name = f"{self.name}/{self.split}/{scene_id:06d}/{im_id:06d}"
        return RGBDFrame(rgb, depth, self.intrinsics(scene_id, im_id, w, h), name=name)

    def mask_path(self, scene_id: int, im_id: int, inst: int, visible: bool = True) -> Path:
        sub = "mask_visib" if visible else "mask"
        path = self.scene_dir(scene_id) / sub / f"{im_id:06d}_{inst:06d}.png"
        if not path.is_file():
            raise HoryonInputError(f"BOP dataset: missing mask {path} ({sub}/{{im:06d}}_{{inst:06d}}.png)")
        return path

    def mask(self, scene_id: int, im_id: int, inst: int, visible: bool = True) -> np.ndarray:
        return read_mask(self.mask_path(scene_id, im_id, inst, visible))

    def visible_fraction(self, scene_id: int, im_id: int, inst: int) -> float:
        """``visib_fract`` from scene_gt_info.json, else the pixel ratio |mask_visib| / |mask| (0 for an empty mask)."""
        inst_ = self.instance(scene_id, im_id, inst)
        if inst_.visib_fract is not None:
            return inst_.visib_fract
        full = int(self.mask(scene_id, im_id, inst, visible=False).sum())
        return float(self.mask(scene_id, im_id, inst, visible=True).sum()) / full if full else 0.0

    # --- objects ----------------------------------------------------------------------------------

    def models_dir(self, kind: str = "eval") -> Path:
        """The model folder for ``kind`` "eval" (metrics) or "full" (pictures), with BOP's fallbacks."""
        if kind not in MODEL_FOLDERS:
            raise HoryonInputError(f"model kind must be 'eval' or 'full', got {kind!r}")
        names = (self.models, *MODEL_FOLDERS[kind]) if kind == "eval" else MODEL_FOLDERS[kind]
        for name in names:
            if (self.root / name).is_dir():
                return self.root / name
        raise HoryonInputError(f"BOP dataset: no model folder in {self.root} (expected {' or '.join(names)}/)")

    @cached_property
    def _object_infos(self) -> dict[int, ObjectInfo]:
        from horyon.data.models_info import load_models_info

        path = self.models_dir("eval") / "models_info.json"
        if not path.is_file():
            raise HoryonInputError(f"BOP dataset: missing {path} (per-object diameter and symmetries, mm)")
        return load_models_info(path)

    def object_ids(self) -> list[int]:
        return sorted(self._object_infos)

    def object_info(self, obj_id: int) -> ObjectInfo:
        infos = self._object_infos
        if obj_id not in infos:
            raise HoryonInputError(
                f"BOP dataset: object {obj_id} not in {self.models_dir('eval') / 'models_info.json'} (have {sorted(infos)})"
            )
        return infos[obj_id]

    def model_path(self, obj_id: int, kind: str = "eval") -> Path:
        path = self.models_dir(kind) / f"obj_{obj_id:06d}.ply"
        if not path.is_file():
            raise HoryonInputError(f"BOP dataset: missing model {path} (PLY in mm)")
        return path

    def model_mesh(self, obj_id: int, kind: str = "eval") -> Mesh:
        return load_mesh(self.model_path(obj_id, kind))

    @cached_property
    def prompt_table(self):
        """The dataset's :class:`~horyon.data.prompts.Prompts` (``prompts.json`` or the override)."""
        from horyon.data.prompts import Prompts

        return Prompts.from_file(self._prompts_path)

    def prompts(self) -> dict[int, dict[str, str]]:
        return self.prompt_table.table
