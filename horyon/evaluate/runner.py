"""The evaluation runner behind ``horyon evaluate``: score a method (or external poses) on a pair list.

For each pair the pose source gives T_A→Q (4×4, mm); the query estimate is T_A→Q · T_A(gt) and is
scored against T_Q(gt) with the BOP'19 metrics and ADD(S)-0.1d (:mod:`horyon.evaluate.scoring`).

OUTDIR holds ``config.json`` (written first), ``per_pair.csv`` (one row appended and flushed per
finished pair), then ``results.json`` and ``results.md`` (atomic, at the end). Rerunning into the
same OUTDIR resumes from ``per_pair.csv``; the summary is always computed from that file's rows in
pair-list order, so an interrupted-and-resumed run ends with the same numbers as an uninterrupted
one. A different config refuses unless ``overwrite``, which deletes only in a folder holding a
horyon evaluation. One run at a time per OUTDIR: a second one fails at once (its lock,
:mod:`horyon.evaluate.run_lock`). ``shard=(i, n)`` evaluates pairs i, i+n, i+2n, … of the list;
:func:`merge_shards` combines the shards' OUTDIRs.
"""

from __future__ import annotations

import csv
import hashlib
import inspect
import io
import json
import math
import shutil
import time
import warnings
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from horyon.data.base import PoseDataset
from horyon.data.pairs import Pair, read_pairs
from horyon.errors import HoryonInputError
from horyon.evaluate.report import PairRecord, build_results, print_table, to_markdown
from horyon.evaluate.sanity import SANITY_METHODS
from horyon.io.images import atomic_write_text

CROP_MODES = ("oracle", "none", "gdino", "self")
MASK_MODES = ("oracle", "predicted")
PRED_HEADER = ("pair_id", "r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32", "r33", "tx_mm", "ty_mm", "tz_mm")
POSE_COLUMNS = PRED_HEADER[1:]
VSD_TAU_COLUMNS = tuple(f"e_vsd_tau{k:02d}" for k in range(5, 51, 5))
PER_PAIR_HEADER = (
    "pair_id", "obj_id", "scene_a", "im_a", "inst_a", "scene_q", "im_q", "inst_q",
    "failed", "reason", "seconds", *POSE_COLUMNS, *VSD_TAU_COLUMNS,
    "e_mssd", "e_mspd", "e_add", "add_type", "vsd_recall", "mssd_recall", "mspd_recall", "ar", "add_correct",
    "iou_a", "iou_q", "n_matches", "n_inliers", "shortcuts",
)
# Config keys that say where things are, not what was evaluated: ignored when comparing configs.
LOCATION_KEYS = ("dataset", "pairs", "poses", "prompts")
OWNED_OUTPUTS = ("config.json", "per_pair.csv", "results.json", "results.md", "viz", "detections")


@dataclass
class EvalOptions:
    """Everything ``horyon evaluate`` takes. Exactly one of ``method`` / ``poses``."""

    dataset: Path
    pairs: Path
    out: Path
    method: str | None = None
    poses: Path | None = None
    split: str | None = None  # default: the format's test split ("test" for BOP)
    format: str = "bop"  # "bop" or "real275"
    models: str = "models_eval"
    crop: str = "oracle"
    mask: str = "oracle"
    prompt_type: str = "standard"
    prompts: Path | None = None
    checkpoint: str | None = None
    detector: str | None = None
    localiser: str | None = None  # localiser checkpoint for --crop self (None: the packaged one)
    viz_pairs: int = 0
    shard: tuple[int, int] | None = None
    limit: int | None = None
    overwrite: bool = False
    progress: bool = True
    method_options: dict = field(default_factory=dict)


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` (0 ≤ i < n) → (i, n)."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise HoryonInputError(f"--shard must be i/n with integers 0 <= i < n, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise HoryonInputError(f"--shard must be i/n with 0 <= i < n, got {text!r}")
    return i, n


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _weights_sha256(path: str | None, which: str) -> str | None:
    """Content hash of the weights a run uses (the given file, else the packaged one), so that a resume
    with other weights behind the same path is refused."""
    if path is None:
        if which == "horyon":
            from horyon.model import default_checkpoint_path as default
        else:
            from horyon.localise.self_localise import default_localiser_path as default
        path = default()
    return _sha256(Path(path)) if path is not None and Path(path).is_file() else None


def _fnum(x: float) -> str:
    """Exact text of a float (shortest round-trip repr), so resumed runs re-read identical values."""
    return repr(float(x))


# --- external poses -------------------------------------------------------------------------------


def check_rotation(R: np.ndarray, where: str, tol: float = 0.02) -> None:
    """Refuse a matrix that is not a rotation: |RRᵀ − I| > ``tol`` (stored LM-O rotations reach 0.01),
    or a mirror (det < 0)."""
    if not np.all(np.isfinite(R)):
        raise HoryonInputError(f"{where}: the pose holds non-finite values")
    dev = float(np.abs(R @ R.T - np.eye(3)).max())
    if dev > tol or np.linalg.det(R) <= 0:
        raise HoryonInputError(
            f"{where}: r11…r33 is not a rotation (|R Rᵀ − I| = {dev:.3g}, det = {np.linalg.det(R):.3g}; "
            f"expected an orthonormal matrix with det +1)"
        )


def read_predictions(path: str | Path) -> dict[int, np.ndarray]:
    """predictions.csv (header exactly ``pair_id,r11,…,r33,tx_mm,ty_mm,tz_mm``) → pair_id → T_A→Q 4×4 (mm).

    Every rotation must be one (:func:`check_rotation`); translations that all stay below 10 mm
    draw a warning, since they look like metres.
    """
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"predictions file not found: {path}")
    out: dict[int, np.ndarray] = {}
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != PRED_HEADER:
            raise HoryonInputError(f"{path}: header must be exactly {','.join(PRED_HEADER)}, got {header}")
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(PRED_HEADER):
                raise HoryonInputError(f"{path} line {line_no}: expected {len(PRED_HEADER)} values, got {len(row)}")
            try:
                pair_id = int(row[0])
                vals = np.array([float(v) for v in row[1:]], dtype=np.float64)
            except ValueError:
                raise HoryonInputError(f"{path} line {line_no}: pair_id must be an integer and the rest numbers") from None
            if pair_id in out:
                raise HoryonInputError(f"{path} line {line_no}: duplicate pair_id {pair_id}")
            T = np.eye(4, dtype=np.float64)
            T[:3, :3] = vals[:9].reshape(3, 3)
            T[:3, 3] = vals[9:]
            check_rotation(T[:3, :3], f"{path} line {line_no} (pair {pair_id})")
            if not np.all(np.isfinite(T[:3, 3])):
                raise HoryonInputError(f"{path} line {line_no} (pair {pair_id}): the translation holds non-finite values")
            out[pair_id] = T
    if out and max(float(np.linalg.norm(T[:3, 3])) for T in out.values()) < 10.0:
        warnings.warn(
            f"{path}: every translation is below 10 mm; tx_mm, ty_mm, tz_mm must be millimetres (metres × 1000?)",
            stacklevel=2,
        )
    return out


def predictions_to_csv(poses_a2q_mm: dict[int, np.ndarray]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PRED_HEADER)
    for pair_id in sorted(poses_a2q_mm):
        T = np.asarray(poses_a2q_mm[pair_id], dtype=np.float64)
        writer.writerow([pair_id, *(_fnum(v) for v in T[:3, :3].reshape(-1)), *(_fnum(v) for v in T[:3, 3])])
    return buf.getvalue()


def write_predictions(path: str | Path, poses_a2q_mm: dict[int, np.ndarray], overwrite: bool = False) -> None:
    """Write T_A→Q poses (mm) as predictions.csv, atomically; refuse to replace a file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise HoryonInputError(f"{path} exists; pass overwrite to replace it")
    atomic_write_text(path, predictions_to_csv(poses_a2q_mm))


# --- pose sources ---------------------------------------------------------------------------------


@dataclass
class _Outcome:
    T_a2q_mm: np.ndarray | None
    reason: str = ""
    estimate: Any = None  # PoseEstimate of a real method


class _Views:
    """Lazy, cached access to the images of a dataset (pairs reuse images a lot)."""

    def __init__(self, dataset: PoseDataset, cache_size: int = 32) -> None:
        self.dataset = dataset
        self.frame = lru_cache(maxsize=cache_size)(dataset.frame)
        self.mask = lru_cache(maxsize=4 * cache_size)(lambda s, i, k: dataset.mask(s, i, k, visible=True))
        self.query_depth = lru_cache(maxsize=cache_size)(self._query_depth)

    def _query_depth(self, scene: int, im: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(depth mm (H, W), K (3, 3), width) for scoring, without decoding the colour image when possible."""
        ds = self.dataset
        if hasattr(ds, "depth_mm") and hasattr(ds, "intrinsics"):
            depth = ds.depth_mm(scene, im)
            h, w = depth.shape
            return depth, ds.intrinsics(scene, im, w, h).K, w
        frame = self.frame(scene, im)
        return frame.depth_m.astype(np.float64) * 1000.0, frame.intrinsics.K, frame.width


def _instance(dataset: PoseDataset, scene: int, im: int, inst: int):
    insts = dataset.instances(scene, im)
    if not 0 <= inst < len(insts):
        raise HoryonInputError(f"{dataset.root}: scene {scene} image {im} has no instance {inst}")
    return insts[inst]


class _PoseSource:
    """Gives T_A→Q for a pair. ``load`` reads the inputs (dataset errors stop the run);
    ``__call__`` estimates (its exceptions fail only that pair)."""

    def load(self, pair: Pair, inst_a, inst_q, views: _Views) -> Any:
        return None

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> _Outcome:
        raise NotImplementedError


class _SanitySource(_PoseSource):
    def __init__(self, name: str) -> None:
        self.fn = SANITY_METHODS[name]

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> _Outcome:
        return _Outcome(self.fn(inst_a.T_m2c_mm, inst_q.T_m2c_mm))


class _ExternalSource(_PoseSource):
    def __init__(self, poses: dict[int, np.ndarray]) -> None:
        self.poses = poses

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> _Outcome:
        T = self.poses.get(pair.pair_id)
        return _Outcome(T) if T is not None else _Outcome(None, "no prediction for this pair")


class _MethodSource(_PoseSource):
    """A :class:`~horyon.pipeline.api.PoseMethod` fed with oracle hints as ``crop`` / ``mask`` ask."""

    def __init__(self, method: Any, crop: str, mask: str) -> None:
        self.method, self.crop, self.mask = method, crop, mask

    def _hint(self, views: _Views, inst):
        from horyon.geometry.crop import box_from_mask
        from horyon.pipeline.api import ViewHint

        hint = ViewHint()
        if self.crop == "oracle" or self.mask == "oracle":
            gt_mask = views.mask(inst.scene_id, inst.im_id, inst.inst)
            if self.crop == "oracle":
                box = box_from_mask(gt_mask) or inst.bbox_visib
                hint.box_xywh = None if box is None else tuple(float(v) for v in box)
            if self.mask == "oracle":
                hint.mask = gt_mask
        return hint

    def load(self, pair: Pair, inst_a, inst_q, views: _Views) -> tuple:
        anchor = views.frame(pair.scene_a, pair.im_a)
        query = views.frame(pair.scene_q, pair.im_q)
        return anchor, query, self._hint(views, inst_a), self._hint(views, inst_q)

    def __call__(self, inputs: tuple, pair: Pair, inst_a, inst_q, prompt: str | None) -> _Outcome:
        anchor, query, hint_a, hint_q = inputs
        est = self.method.estimate(anchor, query, prompt, hint_a, hint_q)
        if not est.success:
            return _Outcome(None, est.reason or "method reported failure", est)
        for side, m, frame in (("anchor", est.mask_anchor, anchor), ("query", est.mask_query, query)):
            if m is not None and np.shape(m) != frame.depth_m.shape:
                return _Outcome(None, f"predicted {side} mask has shape {np.shape(m)}, not the image's {frame.depth_m.shape}", est)
            if m is not None and not np.asarray(m).any():
                return _Outcome(None, f"empty predicted {side} mask", est)
        T = np.array(est.transform, dtype=np.float64)
        T[:3, 3] *= 1000.0  # metres → mm
        return _Outcome(T, "", est)


def _build_method(opts: EvalOptions, out: Path) -> Any:
    try:
        from horyon.pipeline import build_method
    except ImportError as exc:
        raise HoryonInputError(
            f"--method {opts.method}: the pose pipeline (horyon.pipeline.build_method) is not available in this "
            f"install ({exc}); built-in methods: {', '.join(SANITY_METHODS)}, or score poses with --poses FILE"
        ) from None
    options = dict(opts.method_options)
    if opts.checkpoint is not None:
        options["checkpoint"] = opts.checkpoint
    if opts.detector is not None and opts.crop != "gdino":
        raise HoryonInputError(f"--detector is only used with --crop gdino (got --crop {opts.crop})")
    if opts.localiser is not None and opts.crop != "self":
        raise HoryonInputError(f"--localiser is only used with --crop self (got --crop {opts.crop})")
    if opts.crop in ("gdino", "self"):
        options["localiser_options"] = _localiser_options(opts, out, dict(options.get("localiser_options", {})))
    try:
        return build_method(opts.method, crop=opts.crop, mask=opts.mask, **options)
    except TypeError as exc:  # e.g. --checkpoint for a method without a model
        raise HoryonInputError(f"--method {opts.method} does not take the options {sorted(options)}: {exc}") from None


def _localiser_options(opts: EvalOptions, out: Path, given: dict) -> dict:
    """Options for the gdino / self localiser: the detector, the model checkpoint and the detection cache
    (OUTDIR/detections, one entry per image and prompt), each passed where the localiser takes it."""
    from horyon.pipeline.registry import LOCALISERS, resolve

    params = inspect.signature(resolve(LOCALISERS[opts.crop], f"crop mode {opts.crop!r}")).parameters
    wanted = {"cache_dir": str(out / "detections"), "detector": opts.detector, "model": opts.localiser}
    for key, value in wanted.items():
        if value is not None and key in params:
            given.setdefault(key, value)
    return given


# --- per_pair.csv ---------------------------------------------------------------------------------


def _row(pair: Pair, outcome: _Outcome, failed: bool, reason: str, seconds: float, scores, ious) -> list[str]:
    pose = [""] * len(POSE_COLUMNS)
    if outcome.T_a2q_mm is not None and not failed:
        T = outcome.T_a2q_mm
        pose = [_fnum(v) for v in (*T[:3, :3].reshape(-1), *T[:3, 3])]
    est = outcome.estimate
    return [
        str(pair.pair_id), str(pair.obj_id), str(pair.scene_a), str(pair.im_a), str(pair.inst_a),
        str(pair.scene_q), str(pair.im_q), str(pair.inst_q),
        "1" if failed else "0", " ".join(reason.split())[:300], f"{seconds:.4f}", *pose,
        *(_fnum(v) for v in scores.e_vsd),
        _fnum(scores.e_mssd), _fnum(scores.e_mspd), _fnum(scores.e_add), scores.add_type,
        _fnum(scores.vsd_recall), _fnum(scores.mssd_recall), _fnum(scores.mspd_recall), _fnum(scores.ar),
        "1" if scores.add_correct else "0",
        *("" if v is None else _fnum(v) for v in ious),
        str(getattr(est, "n_matches", "") if est is not None else ""),
        str(getattr(est, "n_inliers", "") if est is not None else ""),
        json.dumps(scores.shortcuts, sort_keys=True),
    ]


def _record(row: dict[str, str]) -> PairRecord:
    from horyon.evaluate.scoring import PairScores

    failed = row["failed"] == "1"
    scores = PairScores(
        e_vsd=np.array([float(row[c]) for c in VSD_TAU_COLUMNS], dtype=np.float64),
        e_mssd=float(row["e_mssd"]),
        e_mspd=float(row["e_mspd"]),
        e_add=float(row["e_add"]),
        add_type=row["add_type"],
        vsd_recall=float(row["vsd_recall"]),
        mssd_recall=float(row["mssd_recall"]),
        mspd_recall=float(row["mspd_recall"]),
        ar=float(row["ar"]),
        add_correct=row["add_correct"] == "1",
        shortcuts=json.loads(row["shortcuts"]),
        is_failed=failed,
    )
    iou = lambda v: None if v == "" else float(v)  # noqa: E731
    return PairRecord(int(row["pair_id"]), int(row["obj_id"]), failed, row["reason"], scores, iou(row["iou_a"]), iou(row["iou_q"]))


def read_per_pair(path: Path, repair: bool = False) -> list[dict[str, str]]:
    """Rows of a per_pair.csv. A last line cut short by a kill is dropped (and cut from the file if ``repair``)."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        if repair:
            with path.open("r+b") as fh:
                fh.truncate(len(data))
    reader = csv.reader(io.StringIO(data.decode("utf-8")))
    header = next(reader, None)
    if header is None:
        return []
    if tuple(header) != PER_PAIR_HEADER:
        raise HoryonInputError(f"{path}: not a per_pair.csv of this version of horyon (unexpected header)")
    rows = []
    for line_no, r in enumerate(reader, start=2):
        if len(r) != len(header) or tuple(r) == PER_PAIR_HEADER:  # a repeated header (files joined by hand)
            continue
        if not r[0].strip().isdigit():
            raise HoryonInputError(f"{path} line {line_no}: pair_id {r[0]!r} is not an integer")
        rows.append(dict(zip(header, r)))
    return rows


# --- config ----------------------------------------------------------------------------------------


def portable_locations(config: dict, out: Path) -> dict:
    """``config`` with its file locations (:data:`LOCATION_KEYS`) relative to the run folder ``out``, so
    that config.json and results.json name no absolute local path and a moved folder still reads."""
    import os

    base = Path(out).resolve()
    return {k: (os.path.relpath(v, base) if k in LOCATION_KEYS and isinstance(v, str) and Path(v).is_absolute() else v)
            for k, v in config.items()}


def _identity(config: dict, ignore: tuple[str, ...] = ()) -> dict:
    return {k: v for k, v in config.items() if k not in LOCATION_KEYS and k not in ignore}


def _config_diff(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def _is_our_config(path: Path) -> bool:
    """Whether ``path`` is a config.json written by ``horyon evaluate`` (or its shard merge)."""
    try:
        cfg = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(cfg, dict) and {"pairs_sha256", "crop", "mask", "score_settings"} <= set(cfg)


def _prepare_outdir(out: Path, config: dict, overwrite: bool) -> None:
    """Create OUTDIR; refuse a different config (or unknown results) unless ``overwrite``, which clears it.

    ``overwrite`` deletes only in a folder that holds a horyon evaluation (its config.json), or nothing
    of ours at all: never ``viz/`` or ``detections/`` of some other program's folder.
    """
    cfg_path = out / "config.json"
    if out.exists() and not out.is_dir():
        raise HoryonInputError(f"--out {out} exists and is not a folder")
    existing = [n for n in OWNED_OUTPUTS if (out / n).exists()]
    if overwrite and existing and not _is_our_config(cfg_path):
        raise HoryonInputError(
            f"--out {out} holds {existing} but is not a horyon evaluation folder (no config.json of ours): "
            "--overwrite deletes only in a folder that `horyon evaluate` wrote; choose another --out"
        )
    if existing and not overwrite:
        if not cfg_path.is_file():
            raise HoryonInputError(f"--out {out} holds {existing} but no config.json; pass --overwrite to replace them")
        old = json.loads(cfg_path.read_text())
        diff = _config_diff(_identity(old), _identity(config))
        if diff:
            raise HoryonInputError(
                f"--out {out} holds a run with a different config (differs in: {', '.join(diff)}); "
                "use another --out or pass --overwrite to discard it"
            )
    if overwrite:
        for name in existing:
            p = out / name
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(cfg_path, json.dumps(portable_locations(config, out), indent=2, sort_keys=True) + "\n")


def _make_config(opts: EvalOptions, dataset: PoseDataset, n_pairs_in_file: int, method: Any) -> dict:
    from dataclasses import asdict

    from horyon import __version__ as horyon_version

    from horyon.evaluate.scoring import ScoreSettings

    prompts_path = Path(opts.prompts) if opts.prompts else Path(dataset.root) / "prompts.json"
    settings = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(ScoreSettings()).items()}
    method_cfg = getattr(getattr(method, "config", None), "to_dict", None)
    config = {
        "dataset": str(Path(opts.dataset).resolve()),
        "dataset_name": Path(opts.dataset).resolve().name,
        "format": opts.format,
        "split": opts.split if opts.split else getattr(dataset, "split", None),
        "models": opts.models,
        "pairs": str(Path(opts.pairs).resolve()),
        "pairs_sha256": _sha256(Path(opts.pairs)),
        "n_pairs_in_file": n_pairs_in_file,
        "method": opts.method if opts.method else "poses",
        "method_config": json.loads(json.dumps(method_cfg(), default=str)) if method_cfg else None,
        "poses": str(Path(opts.poses).resolve()) if opts.poses else None,
        "poses_sha256": _sha256(Path(opts.poses)) if opts.poses else None,
        "crop": opts.crop,
        "mask": opts.mask,
        "prompt_type": opts.prompt_type,
        "prompts": str(prompts_path.resolve()),
        "prompts_sha256": _sha256(prompts_path) if prompts_path.is_file() else None,
        "checkpoint": opts.checkpoint,
        "checkpoint_sha256": _weights_sha256(opts.checkpoint, "horyon") if opts.method == "horyon" else None,
        "detector": opts.detector,
        "localiser": opts.localiser,
        "localiser_sha256": _weights_sha256(opts.localiser, "localiser") if opts.crop == "self" else None,
        "horyon_version": horyon_version,
        "score_settings": settings,
        "shard": None if opts.shard is None else f"{opts.shard[0]}/{opts.shard[1]}",
    }
    return json.loads(json.dumps(config, sort_keys=True))  # the form config.json holds, so reruns compare equal


def _check_options(opts: EvalOptions) -> None:
    if (opts.method is None) == (opts.poses is None):
        raise HoryonInputError("give exactly one of --method NAME or --poses predictions.csv")
    if opts.crop not in CROP_MODES:
        raise HoryonInputError(f"--crop must be one of {list(CROP_MODES)}, got {opts.crop!r}")
    if opts.mask not in MASK_MODES:
        raise HoryonInputError(f"--mask must be one of {list(MASK_MODES)}, got {opts.mask!r}")
    from horyon.data.prompts import PROMPT_TYPES

    if opts.prompt_type not in PROMPT_TYPES:
        raise HoryonInputError(f"--prompt-type must be one of {list(PROMPT_TYPES)}, got {opts.prompt_type!r}")
    if opts.limit is not None and opts.limit < 1:
        raise HoryonInputError(f"--limit must be >= 1, got {opts.limit}")
    if opts.viz_pairs < 0:
        raise HoryonInputError(f"--viz-pairs must be >= 0, got {opts.viz_pairs}")


def _object_names(dataset: PoseDataset) -> dict[int, str]:
    try:
        return {k: v.get("name", str(k)) for k, v in dataset.prompts().items()}
    except HoryonInputError:
        return {}


def _shard_selection(pairs: list[Pair], shard: tuple[int, int] | None) -> list[Pair]:
    return pairs if shard is None else pairs[shard[0] :: shard[1]]


# --- the run ---------------------------------------------------------------------------------------


def _validate_pairs(dataset: PoseDataset, pairs: list[Pair], pairs_path: Path) -> None:
    for p in pairs:
        for scene, im, inst in ((p.scene_a, p.im_a, p.inst_a), (p.scene_q, p.im_q, p.inst_q)):
            obj = _instance(dataset, scene, im, inst).obj_id
            if obj != p.obj_id:
                raise HoryonInputError(
                    f"{pairs_path}: pair {p.pair_id}: scene {scene} image {im} instance {inst} is object {obj}, "
                    f"not {p.obj_id} (was the pair list made for this dataset?)"
                )


def _open_dataset(opts: EvalOptions) -> PoseDataset:
    from horyon.data import DATASET_FORMATS, open_dataset

    opts.split = opts.split or DATASET_FORMATS.get(opts.format, "test")
    return open_dataset(opts.dataset, opts.split, opts.format, opts.models, opts.prompts)


def run_evaluation(opts: EvalOptions, method: Any = None, dataset: PoseDataset | None = None) -> dict:
    """Run (or resume) an evaluation into ``opts.out``; returns the ``results.json`` dictionary.

    ``method`` may be a ready :class:`~horyon.pipeline.api.PoseMethod` (its ``name`` is recorded) instead
    of building ``opts.method`` by name; ``dataset`` may be any :class:`PoseDataset` (default: BOP reader).
    The run holds OUTDIR's lock (:mod:`horyon.evaluate.run_lock`): a second run there fails at once.
    """
    from horyon.evaluate.run_lock import run_folder_lock

    if method is not None:
        opts.method = getattr(method, "name", type(method).__name__)
    _check_options(opts)
    with run_folder_lock(Path(opts.out)):
        return _run_evaluation(opts, method, dataset)


def _run_evaluation(opts: EvalOptions, method: Any, dataset: PoseDataset | None) -> dict:
    from horyon.evaluate.scoring import ObjectEvalModel, ScoreSettings

    out = Path(opts.out)
    dataset = dataset or _open_dataset(opts)
    all_pairs = read_pairs(opts.pairs)
    shard_pairs = _shard_selection(all_pairs, opts.shard)
    selection = shard_pairs[: opts.limit] if opts.limit else shard_pairs
    _validate_pairs(dataset, selection, Path(opts.pairs))

    if opts.poses is not None:
        poses = read_predictions(opts.poses)
        unknown = sorted(set(poses) - {p.pair_id for p in all_pairs})
        if unknown:
            raise HoryonInputError(f"{opts.poses}: pair ids not in {opts.pairs}: {unknown[:10]}")
        source = _ExternalSource(poses)
    elif opts.method in SANITY_METHODS and method is None:
        source = _SanitySource(opts.method)
    else:
        method = method if method is not None else _build_method(opts, out)
        source = _MethodSource(method, opts.crop, opts.mask)
    prompts = None
    if isinstance(source, _MethodSource) and _uses_prompts(source.method, opts.crop):
        prompts = _prompt_table(dataset, opts)
        prompts.check([p.obj_id for p in selection], opts.prompt_type)
    viz = _viz_function() if opts.viz_pairs else None

    config = _make_config(opts, dataset, len(all_pairs), getattr(source, "method", None))
    _prepare_outdir(out, config, opts.overwrite)

    per_pair = out / "per_pair.csv"
    rows = read_per_pair(per_pair, repair=True)
    allowed = {p.pair_id for p in shard_pairs}
    stray = [r["pair_id"] for r in rows if int(r["pair_id"]) not in allowed]
    if stray:
        raise HoryonInputError(f"{per_pair}: rows for pairs outside this pair list / shard: {stray[:10]}")
    done = {int(r["pair_id"]) for r in rows}
    todo = [p for p in selection if p.pair_id not in done]

    settings = ScoreSettings()
    models: dict[int, Any] = {}
    views = _Views(dataset)
    viz_ids = {p.pair_id for p in selection[: opts.viz_pairs]}
    new_file = not per_pair.is_file() or per_pair.stat().st_size == 0
    t_start = time.perf_counter()
    n_failed_now = 0
    with per_pair.open("a", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        if new_file:
            writer.writerow(PER_PAIR_HEADER)
            fh.flush()
        bar = _progress(len(selection), len(selection) - len(todo), opts.progress)
        for pair in todo:
            t0 = time.perf_counter()
            inst_a = _instance(dataset, pair.scene_a, pair.im_a, pair.inst_a)
            inst_q = _instance(dataset, pair.scene_q, pair.im_q, pair.inst_q)
            model = models.get(pair.obj_id)
            if model is None:
                model = models[pair.obj_id] = ObjectEvalModel.from_parts(
                    dataset.model_mesh(pair.obj_id, "eval"), dataset.object_info(pair.obj_id)
                )
            prompt = prompts.prompt_for(pair.obj_id, opts.prompt_type) if prompts is not None else None
            outcome, scores, ious = _evaluate_pair(source, pair, inst_a, inst_q, views, prompt, model, settings)
            failed = outcome.T_a2q_mm is None
            writer.writerow(_row(pair, outcome, failed, outcome.reason, time.perf_counter() - t0, scores, ious))
            fh.flush()
            n_failed_now += failed
            if viz is not None and pair.pair_id in viz_ids:
                _save_viz(viz, out / "viz", pair, dataset, views, outcome, inst_a, inst_q)
            bar.update(1)
            bar.set_postfix(failed=n_failed_now, refresh=False)
        bar.close()
    elapsed = time.perf_counter() - t_start

    results = finalise(out, config, selection, _object_names(dataset), n_total=len(shard_pairs))
    if todo:
        print(f"evaluated {len(todo)} pairs in {elapsed:.1f} s ({len(todo) / max(elapsed, 1e-9):.1f} pairs/s)")
    return results


def _evaluate_pair(source, pair: Pair, inst_a, inst_q, views: _Views, prompt, model, settings):
    """(outcome, PairScores, (iou_a, iou_q)) of one pair; any failure of the source scores 0 with its reason."""
    from horyon.evaluate.metrics import mask_iou
    from horyon.evaluate.scoring import PairScores, score_pose

    inputs = source.load(pair, inst_a, inst_q, views)
    try:
        outcome = source(inputs, pair, inst_a, inst_q, prompt)
    except Exception as exc:  # a method crashing on one pair fails that pair, not the run
        outcome = _Outcome(None, f"{type(exc).__name__}: {exc}")
    if outcome.T_a2q_mm is not None and not _is_pose(outcome.T_a2q_mm):
        outcome = _Outcome(None, "invalid pose (not a finite 4x4 homogeneous transform)", outcome.estimate)
    if outcome.T_a2q_mm is None:
        return outcome, PairScores.failed(add_type="adi" if model.is_symmetric else "add"), (None, None)
    depth_q, K_q, width = views.query_depth(pair.scene_q, pair.im_q)
    T_est = outcome.T_a2q_mm @ inst_a.T_m2c_mm
    scores = score_pose(model, T_est, inst_q.T_m2c_mm, depth_q, K_q, width, settings)
    return outcome, scores, _ious(outcome.estimate, views, inst_a, inst_q, mask_iou)


def _is_pose(T: np.ndarray) -> bool:
    T = np.asarray(T)
    return T.shape == (4, 4) and bool(np.all(np.isfinite(T))) and bool(np.all(np.abs(T[3] - [0, 0, 0, 1]) < 1e-9))


def _ious(est, views: _Views, inst_a, inst_q, mask_iou) -> tuple[float | None, float | None]:
    if est is None:
        return (None, None)
    out = []
    for pred, inst in ((est.mask_anchor, inst_a), (est.mask_query, inst_q)):
        out.append(None if pred is None else mask_iou(pred, views.mask(inst.scene_id, inst.im_id, inst.inst)))
    return tuple(out)


def _uses_prompts(method: Any, crop: str) -> bool:
    """Whether the method reads the prompt: a text-driven localiser, or a correspondence stage whose
    ``uses_prompt`` is not False (SIFT† and XFeat† need no prompt table at all)."""
    stage = getattr(method, "correspondences", None)
    return crop in ("self", "gdino") or getattr(stage, "uses_prompt", True)


def _prompt_table(dataset: PoseDataset, opts: EvalOptions):
    from horyon.data.prompts import Prompts

    if opts.prompts is not None:
        return Prompts.from_file(opts.prompts)
    table = getattr(dataset, "prompt_table", None)
    return table if table is not None else Prompts.from_dict(dataset.prompts(), source=f"{dataset.root} prompts")


def _progress(total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="pair", desc="evaluate", disable=not enabled, dynamic_ncols=True)


def _viz_function():
    try:
        from horyon.viz import save_pair_pictures
    except ImportError as exc:
        raise HoryonInputError(f"--viz-pairs needs horyon.viz.save_pair_pictures, not available in this install ({exc})") from None
    return save_pair_pictures


def _save_viz(viz, folder: Path, pair: Pair, dataset, views: _Views, outcome: _Outcome, inst_a, inst_q) -> None:
    from horyon.geometry.pose import invert_pose
    from horyon.pipeline.api import PoseEstimate

    est = outcome.estimate
    if est is None:
        if outcome.T_a2q_mm is None:
            est = PoseEstimate.failure(outcome.reason)
        else:
            T_m = outcome.T_a2q_mm.copy()
            T_m[:3, 3] /= 1000.0
            est = PoseEstimate(transform=T_m, success=True)
    T_gt_m = inst_q.T_m2c_mm @ invert_pose(inst_a.T_m2c_mm)
    T_gt_m[:3, 3] /= 1000.0
    try:
        viz(
            folder, pair.pair_id, views.frame(pair.scene_a, pair.im_a), views.frame(pair.scene_q, pair.im_q), est,
            model_mesh_mm=dataset.model_mesh(pair.obj_id, "full"), T_a_m2c_mm=inst_a.T_m2c_mm, T_gt_a2q_m=T_gt_m,
            anchor_mask=views.mask(inst_a.scene_id, inst_a.im_id, inst_a.inst),
            query_mask=views.mask(inst_q.scene_id, inst_q.im_id, inst_q.inst),
        )
    except Exception as exc:  # pictures are a by-product: never lose an evaluation to them
        print(f"warning: pictures for pair {pair.pair_id} failed: {type(exc).__name__}: {exc}")


def finalise(out: Path, config: dict, selection: list[Pair], names: dict[int, str], n_total: int | None = None) -> dict:
    """Summarise ``out/per_pair.csv`` (rows of ``selection``, in its order) into results.json / results.md.

    ``n_total``: pairs in the whole list (or shard), when ``selection`` is only its first ``--limit``.
    """
    rows = {int(r["pair_id"]): r for r in read_per_pair(out / "per_pair.csv")}
    records = [_record(rows[p.pair_id]) for p in selection if p.pair_id in rows]
    if not records:
        raise HoryonInputError(f"{out}: no evaluated pairs to summarise")
    results = build_results(records, portable_locations(config, out), len(selection) if n_total is None else n_total, names)
    atomic_write_text(out / "results.json", json.dumps(_json_safe(results), indent=2) + "\n")
    atomic_write_text(out / "results.md", to_markdown(results))
    return results


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


# --- shards ----------------------------------------------------------------------------------------


def merge_shards(shard_dirs: list[Path], out: Path, overwrite: bool = False) -> dict:
    """Combine complete shard OUTDIRs (same config, shards 0..n-1 of one pair list) into ``out``."""
    from horyon.evaluate.run_lock import run_folder_lock

    with run_folder_lock(Path(out)):
        return _merge_shards(shard_dirs, Path(out), overwrite)


def _merge_shards(shard_dirs: list[Path], out: Path, overwrite: bool) -> dict:
    if not shard_dirs:
        raise HoryonInputError("--merge needs the shard OUTDIRs")
    configs, shards = [], {}
    for d in shard_dirs:
        d = Path(d)
        cfg_path, res_path = d / "config.json", d / "results.json"
        if not cfg_path.is_file() or not res_path.is_file():
            raise HoryonInputError(f"{d}: not a finished evaluation (needs config.json and results.json)")
        cfg = json.loads(cfg_path.read_text())
        res = json.loads(res_path.read_text())
        if not cfg.get("shard"):
            raise HoryonInputError(f"{d}: not a shard (it was run without --shard)")
        if not res.get("complete"):
            raise HoryonInputError(f"{d}: shard {cfg['shard']} is incomplete ({res['n_pairs']} of {res['n_pairs_selected']} pairs); rerun it")
        i, n = parse_shard(cfg["shard"])
        if i in shards:
            raise HoryonInputError(f"{d}: shard {cfg['shard']} given twice")
        shards[i] = (d, n)
        configs.append((d, cfg))
    ref_dir, ref = configs[0]
    # locations are stored relative to the shard's folder: make them absolute again
    ref = {k: (str((Path(ref_dir) / v).resolve()) if k in LOCATION_KEYS and isinstance(v, str) else v) for k, v in ref.items()}
    for d, cfg in configs[1:]:
        diff = _config_diff(_identity(ref, ("shard",)), _identity(cfg, ("shard",)))
        if diff:
            raise HoryonInputError(f"cannot merge {ref_dir} and {d}: configs differ in {', '.join(diff)}")
    n = {v[1] for v in shards.values()}
    if len(n) != 1 or sorted(shards) != list(range(next(iter(n)))):
        raise HoryonInputError(f"--merge needs shards 0..n-1 of one split, got {sorted(cfg['shard'] for _, cfg in configs)}")
    n = next(iter(n))
    position = _pair_positions(ref)
    rows: list[tuple[int, dict]] = []
    for i, (d, _) in sorted(shards.items()):
        for j, r in enumerate(read_per_pair(d / "per_pair.csv")):
            pos = position.get(int(r["pair_id"])) if position else j * n + i  # shards append in list order
            if pos is None:
                raise HoryonInputError(f"{d / 'per_pair.csv'}: pair {r['pair_id']} is not in {ref['pairs']}")
            rows.append((pos, r))
    rows.sort(key=lambda t: t[0])
    ids = [int(r["pair_id"]) for _, r in rows]
    if len(set(ids)) != len(ids) or len(rows) != ref["n_pairs_in_file"]:
        raise HoryonInputError(
            f"merged shards hold {len(set(ids))} distinct pairs ({len(ids)} rows) but the pair list has {ref['n_pairs_in_file']}"
        )
    config = dict(ref, shard=None)
    out = Path(out)
    _prepare_outdir(out, config, overwrite)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PER_PAIR_HEADER)
    writer.writerows([r[c] for c in PER_PAIR_HEADER] for _, r in rows)
    atomic_write_text(out / "per_pair.csv", buf.getvalue())
    selection = [_pair_of(r) for _, r in rows]
    names = {o["obj_id"]: o["name"] for d, _ in shards.values() for o in json.loads((d / "results.json").read_text())["per_object"]}
    return finalise(out, config, selection, names)


def _pair_positions(config: dict) -> dict[int, int] | None:
    """pair_id → position in the pair list, when the config's pairs file is here (same content)."""
    path = Path(config["pairs"])
    if not path.is_file() or _sha256(path) != config["pairs_sha256"]:
        return None
    return {p.pair_id: k for k, p in enumerate(read_pairs(path))}


def _pair_of(row: dict[str, str]) -> Pair:
    return Pair(*(int(row[f.name]) for f in fields(Pair)))


def print_summary(results: dict, out: Path) -> None:
    print_table(results)
    print(f"results: {Path(out) / 'results.json'} ({Path(out) / 'results.md'}, {Path(out) / 'per_pair.csv'})")
