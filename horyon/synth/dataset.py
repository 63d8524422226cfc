"""``horyon synth``: write a BOP-format RGB-D dataset of synthetic scenes, resumably.

Layout (the one :class:`horyon.data.bop.BopDataset` reads)::

    OUT/models/obj_{id:06d}.ply + models_info.json   meshes in mm (vertex colours), diameters, symmetries
    OUT/prompts.json, objects.json                    prompts (5 keys) and the attributes behind them
    OUT/camera.json, synth_config.json, README.md, pairs.csv
    OUT/SPLIT/{scene:06d}/rgb, depth, mask, mask_visib, scene_gt.json, scene_gt_info.json, scene_camera.json

A scene counts as finished when its ``scene_gt_info.json`` (written last) exists; rerunning the same
command renders only the unfinished scenes. Every object is a target in ≥ 2 scenes (when there are ≥ 2
scenes), so cross-scene pairs exist.
"""

from __future__ import annotations

import json
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from horyon.core.environment import changed_keys, package_versions
from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text, write_png
from horyon.synth import bop_writer, sources
from horyon.synth.catalog import SynthObject
from horyon.synth.prompts import object_prompts, rendered_colours
from horyon.synth.scene import SceneConfig, ViewResult, render_view, sample_camera, sample_layout
from horyon.synth.textures import IMAGE_SOURCES

TOP_LEVEL = ("models", "prompts.json", "objects.json", "camera.json", "synth_config.json", "README.md", "pairs.csv")
#: Distributions whose versions can shape the files (meshes, textures, renders, noise), recorded in
#: synth_config.json's ``environment``: the same command gave other datasets on other installations.
SYNTH_PACKAGES = ("numpy", "opencv-python-headless", "open3d-cpu", "open3d", "trimesh", "pybullet", "scikit-learn")


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines the generated dataset (same config + seed → same files)."""

    scenes: int = 10
    views_per_scene: int = 10
    seed: int = 0
    objects: tuple[str, ...] = ("procedural",)
    num_objects: int | None = None  # default: about scenes × targets / 3 (each object in ~3 scenes)
    targets_per_scene: int = 3
    split: str = "train"
    pairs: int = 2000  # at most this many anchor/query pairs in pairs.csv
    pair_min_visib: float = 0.5
    scene: SceneConfig = field(default_factory=SceneConfig)

    def validate(self) -> None:
        if self.scenes < 1 or self.views_per_scene < 1:
            raise HoryonInputError(f"--scenes and --views-per-scene must be ≥ 1, got {self.scenes}, {self.views_per_scene}")
        if self.targets_per_scene < 1:
            raise HoryonInputError(f"--targets-per-scene must be ≥ 1, got {self.targets_per_scene}")
        if self.scene.width < 16 or self.scene.height < 16:
            raise HoryonInputError(f"--width/--height must be ≥ 16 px, got {self.scene.width}x{self.scene.height}")
        d0, d1 = self.scene.distractors
        if not 0 <= d0 <= d1:
            raise HoryonInputError(f"--distractors MIN MAX needs 0 ≤ MIN ≤ MAX, got {d0} {d1}")
        if not 0.0 <= self.scene.confusers <= 1.0:
            raise HoryonInputError(f"--confusers must be in [0, 1], got {self.scene.confusers}")
        if not 0.0 <= self.scene.shades <= 1.0:
            raise HoryonInputError(f"--shades must be in [0, 1], got {self.scene.shades}")
        if not self.split or "/" in self.split:
            raise HoryonInputError(f"--split must be a folder name, got {self.split!r}")

    @property
    def object_count(self) -> int:
        if self.num_objects is not None:
            if self.num_objects < self.targets_per_scene:
                raise HoryonInputError(f"--num-objects {self.num_objects} < --targets-per-scene {self.targets_per_scene}")
            return self.num_objects
        slots = self.scenes * self.targets_per_scene
        return max(self.targets_per_scene, slots // 3 if self.scenes >= 3 else slots // 2)

    def to_json(self) -> dict:
        return json.loads(json.dumps(asdict(self)))  # tuples → lists, as read back from the file


def assign_targets(n_objects: int, scenes: int, per_scene: int, seed: int) -> list[list[int]]:
    """Object indices per scene: concatenated random permutations dealt out, no repeat inside a scene.

    With ``scenes × per_scene ≥ 2 × n_objects`` every object lands in at least two scenes.
    """
    rng = np.random.default_rng([seed, 4])
    per_scene = min(per_scene, n_objects)
    queue: list[int] = []
    out = []
    for _ in range(scenes):
        chosen: list[int] = []
        while len(chosen) < per_scene:
            if not queue:
                queue = rng.permutation(n_objects).tolist()
            pos = next((k for k, o in enumerate(queue) if o not in chosen), None)
            if pos is None:  # only repeats left in this permutation: append a fresh one
                queue += rng.permutation(n_objects).tolist()
                continue
            chosen.append(queue.pop(pos))
        out.append(sorted(chosen))
    return out


def _scene_dir(out: Path, cfg: SynthConfig, scene_id: int) -> Path:
    return out / cfg.split / f"{scene_id:06d}"


def scene_finished(out: Path, cfg: SynthConfig, scene_id: int) -> bool:
    info = _scene_dir(out, cfg, scene_id) / "scene_gt_info.json"
    if not info.is_file():
        return False
    try:
        return len(json.loads(info.read_text())) == cfg.views_per_scene
    except json.JSONDecodeError:
        return False


def config_record(cfg: SynthConfig) -> dict:
    """What synth_config.json holds: the config, ``photos`` (the installed photos that texture objects,
    tables and backgrounds, :func:`~horyon.synth.textures.shipped_images`: with other photos, or none,
    the same config makes another dataset) and ``environment`` (Python's and :data:`SYNTH_PACKAGES`'
    versions; recorded, not compared)."""
    from horyon.synth.textures import shipped_images

    return {**cfg.to_json(), "photos": [name for name, _ in shipped_images()],
            "environment": package_versions(SYNTH_PACKAGES)}


def _same_dataset(old: dict, new: dict, ignore: tuple[str, ...] = ()) -> bool:
    """Whether two :func:`config_record` s agree apart from ``environment`` and ``ignore`` (and ``photos``
    when ``old`` was written before photos were recorded)."""
    skip = {"environment", *ignore} | (set() if "photos" in old else {"photos"})
    return {k: v for k, v in old.items() if k not in skip} == {k: v for k, v in new.items() if k not in skip}


def prepare_output(out: Path, cfg: SynthConfig, overwrite: bool) -> bool:
    """Check the output folder. Returns True when it is already complete (nothing to do).

    A folder holding another config, or unrelated files, is refused unless ``overwrite`` (which removes
    only what this generator writes); so is one textured with other photos than this installation
    finds. Resuming under other package versions warns: its scenes then mix both.
    """
    cfg_path = out / "synth_config.json"
    if out.exists() and not out.is_dir():
        raise HoryonInputError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        record = config_record(cfg)
        old = json.loads(cfg_path.read_text()) if cfg_path.is_file() else None
        same = old is not None and _same_dataset(old, record)
        complete = same and (out / "pairs.csv").is_file() and all(
            scene_finished(out, cfg, s) for s in range(cfg.scenes))
        if overwrite:
            if old is None:
                raise HoryonInputError(f"--out {out} is not empty and holds no synth_config.json: refusing to "
                                       "delete files this generator did not write; pick an empty folder")
            for name in (*TOP_LEVEL, old.get("split", cfg.split)):
                p = out / name
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
            return False
        if complete:
            raise HoryonInputError(f"--out {out} already holds this finished dataset; pass --overwrite to "
                                   "regenerate it")
        if old is not None and not same and _same_dataset(old, record, ignore=("photos",)):
            raise HoryonInputError(
                f"--out {out} was textured with the photos {old['photos']}, and this installation finds "
                f"{record['photos']} (scikit-learn's sample images): resuming would mix two datasets; "
                "resume where those photos are installed, or pick an empty folder")
        if not same:
            what = "a dataset made with another configuration" if old is not None else "other files"
            raise HoryonInputError(f"--out {out} holds {what}; resume only with the same arguments, pick an empty "
                                   "folder, or pass --overwrite")
        moved = changed_keys(old["environment"], record["environment"]) if "environment" in old else []
        if moved:
            warnings.warn(f"--out {out} was started under other versions of {', '.join(moved)}: its scenes mix "
                          "both; synth_config.json now records these", stacklevel=3)
    return False


def build_objects(cfg: SynthConfig) -> list[SynthObject]:
    """The dataset's objects with colours computed from their rendered pixels."""
    objects = sources.make_objects(list(cfg.objects), cfg.object_count, cfg.seed, cfg.scene.shades)
    for obj in objects:
        obj.colours = rendered_colours(obj)
    return objects


def models_info_entry(obj: SynthObject) -> dict:
    v = obj.mesh.vertices
    lo, size = v.min(0), v.max(0) - v.min(0)
    entry = {"diameter": round(obj.diameter_mm, 4)}
    for k, axis in enumerate("xyz"):
        entry[f"min_{axis}"] = round(float(lo[k]), 4)
        entry[f"size_{axis}"] = round(float(size[k]), 4)
    if obj.symmetries_discrete:
        entry["symmetries_discrete"] = [np.round(T, 8).ravel().tolist() for T in obj.symmetries_discrete]
    if obj.symmetries_continuous:
        entry["symmetries_continuous"] = obj.symmetries_continuous
    return entry


def write_object_files(out: Path, cfg: SynthConfig, objects: list[SynthObject]) -> dict[int, dict[str, str]]:
    """models/, models_info.json, prompts.json, objects.json, camera.json. Returns the prompts."""
    info, prompts, attrs = {}, {}, {}
    for obj in objects:
        path = out / "models" / f"obj_{obj.obj_id:06d}.ply"
        if not path.is_file():
            bop_writer.write_bytes(path, bop_writer.ply_bytes(obj.mesh))
        info[obj.obj_id] = models_info_entry(obj)
        prompts[obj.obj_id] = object_prompts(obj, np.random.default_rng([cfg.seed, 5, obj.obj_id]))
        attrs[obj.obj_id] = {
            "name": obj.name, "shape": obj.shape_word, "material": obj.material, "pattern": obj.pattern,
            "size_class": obj.size_class, "diameter_mm": round(obj.diameter_mm, 2),
            "colours": {n: round(f, 3) for n, f in zip(obj.colours.names, obj.colours.fractions)},
            "colour_phrase": obj.colours.phrase,
            "source": obj.source,
        }
    bop_writer.write_json(out / "models" / "models_info.json", info)
    atomic_write_text(out / "prompts.json", json.dumps({str(k): v for k, v in prompts.items()}, indent=2) + "\n")
    atomic_write_text(out / "objects.json", json.dumps({str(k): v for k, v in attrs.items()}, indent=2) + "\n")
    K = cfg.scene.K
    camera = {"cx": K[0, 2], "cy": K[1, 2], "depth_scale": 1.0, "fx": K[0, 0], "fy": K[1, 1],
              "height": cfg.scene.height, "width": cfg.scene.width}
    atomic_write_text(out / "camera.json", json.dumps(camera, indent=2) + "\n")
    return prompts


def _gt_entries(view: ViewResult, target_ids: list[int]) -> tuple[list[dict], list[dict]]:
    gts, infos = [], []
    for k, obj_id in enumerate(target_ids):
        T = view.poses_m2c[k]
        gts.append({"cam_R_m2c": np.round(T[:3, :3], 10).ravel().tolist(),
                    "cam_t_m2c": np.round(T[:3, 3], 6).tolist(), "obj_id": int(obj_id)})
        n_all, n_vis = view.px_count_all[k], int(view.masks_visib[k].sum())
        infos.append({"bbox_obj": view.bbox_obj[k], "bbox_visib": bop_writer.bbox_of(view.masks_visib[k]),
                      "px_count_all": int(n_all), "px_count_valid": int((view.masks[k] & (view.depth_mm > 0)).sum()),
                      "px_count_visib": n_vis, "visib_fract": round(n_vis / n_all, 6) if n_all else 0.0})
    return gts, infos


def render_scene(out: Path, cfg: SynthConfig, scene_id: int, targets: list[SynthObject], on_view=None) -> None:
    """Render and write one scene folder (its scene_gt_info.json last)."""
    folder = _scene_dir(out, cfg, scene_id)
    rng = np.random.default_rng([cfg.seed, 2, scene_id])
    layout = sample_layout(targets, rng, cfg.scene)
    K = cfg.scene.K.ravel().tolist()
    scene_gt, scene_info, scene_cam = {}, {}, {}
    for im in range(cfg.views_per_scene):
        vrng = np.random.default_rng([cfg.seed, 3, scene_id, im])
        view = render_view(layout, sample_camera(layout, vrng, cfg.scene), cfg.scene, vrng)
        write_png(folder / "rgb" / f"{im:06d}.png", view.rgb)
        bop_writer.write_depth_mm(folder / "depth" / f"{im:06d}.png", view.depth_mm)
        for k in range(len(targets)):
            bop_writer.write_mask(folder / "mask" / f"{im:06d}_{k:06d}.png", view.masks[k])
            bop_writer.write_mask(folder / "mask_visib" / f"{im:06d}_{k:06d}.png", view.masks_visib[k])
        scene_gt[im], scene_info[im] = _gt_entries(view, [t.obj_id for t in targets])
        T_w2c = view.T_w2c
        scene_cam[im] = {"cam_K": K, "depth_scale": 1.0, "cam_R_w2c": np.round(T_w2c[:3, :3], 10).ravel().tolist(),
                         "cam_t_w2c": np.round(T_w2c[:3, 3], 6).tolist()}
        if on_view is not None:
            on_view()
    bop_writer.write_json(folder / "scene_camera.json", scene_cam)
    bop_writer.write_json(folder / "scene_gt.json", scene_gt)
    bop_writer.write_json(folder / "scene_gt_info.json", scene_info)


def write_pairs_csv(out: Path, cfg: SynthConfig) -> int:
    """pairs.csv: up to ``cfg.pairs`` cross-scene pairs (horyon.data.pairs protocol). Returns the count."""
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import eligible_instances, make_pairs, write_pairs

    ds = BopDataset(out, split=cfg.split, models="models")
    rows = eligible_instances(ds, cfg.pair_min_visib)
    capacity = 0
    for r in rows.values():
        _, counts = np.unique(r[:, 0], return_counts=True)
        capacity += int((counts * (len(r) - counts)).sum()) if len(counts) > 1 else 0
    n = min(cfg.pairs, capacity)
    pairs = make_pairs(ds, n, seed=cfg.seed, min_visib=cfg.pair_min_visib) if n > 0 else []
    write_pairs(out / "pairs.csv", pairs, overwrite=True)
    return len(pairs)


def readme_text(cfg: SynthConfig, objects: list[SynthObject], command: str, n_pairs: int) -> str:
    srcs = sorted({o.source for o in objects})
    lines = [
        "# Synthetic RGB-D object-pose dataset (horyon synth)", "",
        f"Generated by `{command}`.", "",
        f"{cfg.scenes} scenes × {cfg.views_per_scene} views, {cfg.scene.width}x{cfg.scene.height} px, "
        f"{len(objects)} objects, {cfg.targets_per_scene} annotated targets per scene plus unannotated distractors, "
        f"split folder `{cfg.split}/`. Depth: uint16 mm (depth_scale 1.0), "
        + ("with the sensor noise model of horyon.synth.noise." if cfg.scene.depth_noise else "noise-free z-depth of every surface (targets, distractors, support plane); 0 = no surface.")
        + " Masks: `mask/` full silhouette of the instance alone, `mask_visib/` pixels where it is the first surface hit"
        " (distractors occlude). Poses: cam_R_m2c (row-major), cam_t_m2c (mm); scene_camera.json also stores the"
        " world→camera pose (cam_R_w2c, cam_t_w2c; world z up, support plane z = 0).", "",
        "Pixel convention: pixel (u, v) is sampled by one ray through (u + 0.5, v + 0.5).", "",
        "prompts.json: name, standard, generic, no_name, misleading per obj_id; colour words were computed from the "
        "object's rendered pixels (objects.json gives the colour fractions, material, pattern, shape and size class).",
        f"pairs.csv: {n_pairs} anchor/query pairs from different scenes.", "",
        "## Object sources and licences", "",
    ]
    used_kinds = {s.split(":")[0].split(" + ")[0] for s in srcs}
    for kind in ("procedural", "pybullet", "folder"):
        if kind in used_kinds:
            lines.append(f"* {kind}: {sources.LICENCES[kind]}")
    from horyon.synth.textures import shipped_images

    for name, _ in shipped_images():  # photos may texture objects, table tops and backgrounds
        lines.append(f"* photo crops (textures, table tops, backgrounds) from {name}: {IMAGE_SOURCES[name]}")
    lines += ["", "Per object (obj_id: source):", ""] + [f"* {o.obj_id}: {o.source}" for o in objects]
    versions = ", ".join(f"{k} {v}" for k, v in package_versions(SYNTH_PACKAGES).items() if v is not None)
    lines += ["", "## Software", "", (f"Made with {versions} (synth_config.json: `environment`); other versions "
                                       "of these may render other files from the same command.")]
    return "\n".join(lines) + "\n"


_WORKER_STATE: dict = {}


def _init_worker(out: Path, cfg: SynthConfig, objects: list[SynthObject]) -> None:
    _WORKER_STATE.update(out=out, cfg=cfg, objects=objects)


def _render_scene_job(scene_id: int, target_indices: list[int]) -> int:
    st = _WORKER_STATE
    render_scene(st["out"], st["cfg"], scene_id, [st["objects"][i] for i in target_indices])
    return scene_id


def _render_parallel(out: Path, cfg: SynthConfig, objects: list[SynthObject], todo: list[int],
                     assignment: list[list[int]], workers: int, bar) -> None:
    """Scenes spread over ``workers`` processes (spawned: Open3D's thread pool does not survive fork)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                             initargs=(out, cfg, objects)) as pool:
        futures = [pool.submit(_render_scene_job, s, assignment[s]) for s in todo]
        for fut in as_completed(futures):
            fut.result()
            bar.update(cfg.views_per_scene)


@dataclass
class SynthReport:
    out: Path
    scenes_rendered: int
    scenes_skipped: int
    views: int
    seconds: float
    pairs: int


def generate(out: Path, cfg: SynthConfig, overwrite: bool = False, progress: bool = True,
             command: str = "horyon synth", workers: int = 1) -> SynthReport:
    """Write (or finish) the dataset in ``out``; see the module docstring. ``workers`` > 1 renders scenes in
    that many processes (the files are identical either way)."""
    from tqdm import tqdm

    cfg.validate()
    out = Path(out)
    prepare_output(out, cfg, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "synth_config.json", json.dumps(config_record(cfg), indent=2) + "\n")
    objects = build_objects(cfg)
    write_object_files(out, cfg, objects)
    assignment = assign_targets(len(objects), cfg.scenes, cfg.targets_per_scene, cfg.seed)
    todo = [s for s in range(cfg.scenes) if not scene_finished(out, cfg, s)]
    t0 = time.perf_counter()
    with tqdm(total=cfg.scenes * cfg.views_per_scene, initial=(cfg.scenes - len(todo)) * cfg.views_per_scene,
              unit="view", desc="horyon synth", disable=not progress) as bar:
        if workers > 1 and len(todo) > 1:
            _render_parallel(out, cfg, objects, todo, assignment, workers, bar)
        else:
            for s in todo:
                render_scene(out, cfg, s, [objects[i] for i in assignment[s]], on_view=lambda: bar.update(1))
    seconds = time.perf_counter() - t0
    n_pairs = write_pairs_csv(out, cfg)
    atomic_write_text(out / "README.md", readme_text(cfg, objects, command, n_pairs))
    return SynthReport(out, len(todo), cfg.scenes - len(todo), len(todo) * cfg.views_per_scene, seconds, n_pairs)
