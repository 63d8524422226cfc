"""Score one estimated pose against the ground truth with the BOP'19 metrics and ADD(S)-0.1d.

Shortcuts as the BOP toolkit's ``eval_calc_errors.py``: VSD is 1 for every τ when the projected
bounding spheres (radius = diameter / 2) do not overlap; MSSD and ADD/ADI are infinite when
‖t_e − t_g‖ ≥ diameter. MSPD has no shortcut. Recalls are strict (``e < th``).

Usage::

    model = ObjectEvalModel.from_parts(mesh, info)     # once per object
    s = score_pose(model, T_est_mm, T_gt_mm, depth_query_mm, K, width, ScoreSettings())
    summary = summarise([s, ...])                        # percent
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from horyon.data.base import ObjectInfo
from horyon.errors import HoryonInputError
from horyon.evaluate import metrics
from horyon.evaluate.symmetries import stack_symmetries, symmetry_transformations
from horyon.geometry.pose import check_pose
from horyon.render.model_scene import ModelFrameScene
from horyon.core.mesh import Mesh


def _grid_05_50() -> np.ndarray:
    return np.arange(0.05, 0.51, 0.05)


@dataclass
class ScoreSettings:
    """BOP'19 settings. ``mssd_thresholds`` are fractions of the diameter, ``mspd_thresholds_px`` are for a
    640-px-wide image (scaled by width / 640), ``add_threshold`` is a fraction of the diameter."""

    vsd_delta_mm: float = 15.0
    vsd_taus: np.ndarray = field(default_factory=_grid_05_50)  # × diameter (normalised distances)
    vsd_thresholds: np.ndarray = field(default_factory=_grid_05_50)
    vsd_normalized_by_diameter: bool = True
    vsd_cost_type: str = "step"
    mssd_thresholds: np.ndarray = field(default_factory=_grid_05_50)  # × diameter
    mspd_thresholds_px: np.ndarray = field(default_factory=lambda: np.arange(5, 51, 5).astype(np.float64))
    add_threshold: float = 0.1  # × diameter


@dataclass
class ObjectEvalModel:
    """What the metrics need of one object: eval-mesh vertices (V, 3) mm, the mesh, diameter (mm),
    symmetries ``sym_R`` (S, 3, 3) / ``sym_t`` (S, 3) mm (identity first) and a ray-casting scene."""

    obj_id: int
    points_mm: np.ndarray
    mesh: Mesh
    diameter_mm: float
    is_symmetric: bool
    sym_R: np.ndarray
    sym_t: np.ndarray
    scene: ModelFrameScene

    @classmethod
    def from_parts(cls, mesh: Mesh, info: ObjectInfo, max_sym_disc_step: float = 0.01) -> "ObjectEvalModel":
        """Build from the eval mesh (mm) and the ``models_info.json`` entry; the scene is built once here."""
        if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
            raise HoryonInputError(f"object {info.obj_id}: the eval mesh {mesh.name!r} has no vertices or faces")
        sym_R, sym_t = stack_symmetries(symmetry_transformations(info, max_sym_disc_step))
        return cls(
            obj_id=info.obj_id,
            points_mm=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            mesh=mesh,
            diameter_mm=float(info.diameter_mm),
            is_symmetric=info.is_symmetric,
            sym_R=sym_R,
            sym_t=sym_t,
            scene=ModelFrameScene(mesh),
        )

    @property
    def symmetries(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sym_R, self.sym_t


@dataclass
class PairScores:
    """Errors and recalls of one pair. Errors: ``e_vsd`` (n_taus,), ``e_mssd`` / ``e_add`` mm,
    ``e_mspd`` px (``inf`` where a shortcut fired or the pair failed). Recalls in [0, 1]."""

    e_vsd: np.ndarray
    e_mssd: float
    e_mspd: float
    e_add: float
    add_type: str  # "add" or "adi"
    vsd_recall: float
    mssd_recall: float
    mspd_recall: float
    ar: float
    add_correct: bool
    shortcuts: dict = field(default_factory=dict)
    is_failed: bool = False

    @classmethod
    def failed(cls, add_type: str = "add", n_taus: int = 10) -> "PairScores":
        """A failed pair (no pose): every error at its worst, every recall 0 — counted, never dropped."""
        return cls(
            e_vsd=np.ones(n_taus),
            e_mssd=math.inf,
            e_mspd=math.inf,
            e_add=math.inf,
            add_type=add_type,
            vsd_recall=0.0,
            mssd_recall=0.0,
            mspd_recall=0.0,
            ar=0.0,
            add_correct=False,
            shortcuts={},
            is_failed=True,
        )

    def to_dict(self) -> dict:
        """JSON-ready dict (infinite errors → None)."""
        d = asdict(self)
        d["e_vsd"] = [float(x) for x in self.e_vsd]
        for k in ("e_mssd", "e_mspd", "e_add"):
            d[k] = None if not math.isfinite(d[k]) else float(d[k])
        return d


def score_pose(
    model: ObjectEvalModel,
    T_est_mm: np.ndarray,
    T_gt_mm: np.ndarray,
    depth_query_mm: np.ndarray,
    K: np.ndarray,
    width: int,
    settings: ScoreSettings | None = None,
) -> PairScores:
    """Score one estimate. Poses: 4×4 model→query-camera, translation mm, applied as stored.

    Args:
        depth_query_mm: (H, W) z-depth of the query image in mm (0 = no depth), VSD's test depth.
        K: 3×3 query intrinsics. width: image width in px (scales the MSPD thresholds by width / 640).
    """
    s = settings or ScoreSettings()
    T_e = check_pose(T_est_mm, "T_est_mm")
    T_g = check_pose(T_gt_mm, "T_gt_mm")
    depth = np.asarray(depth_query_mm)
    if depth.ndim != 2:
        raise HoryonInputError(f"depth_query_mm: expected an (H, W) depth map in mm, got shape {depth.shape}")
    K = np.asarray(K, dtype=np.float64)
    R_e, t_e, R_g, t_g = T_e[:3, :3], T_e[:3, 3], T_g[:3, :3], T_g[:3, 3]
    d = model.diameter_mm
    pts, syms = model.points_mm, model.symmetries

    spheres_overlap = bool(np.linalg.norm(t_e - t_g) < d)
    projections_overlap = metrics.overlapping_sphere_projections(0.5 * d, t_e, t_g)
    add_type = "adi" if model.is_symmetric else "add"

    if projections_overlap:
        e_vsd = _vsd_windowed(model, T_e, T_g, depth, K, s)
    else:
        e_vsd = np.ones(len(s.vsd_taus))
    if spheres_overlap:
        e_mssd = metrics.mssd(R_e, t_e, R_g, t_g, pts, syms)
        e_add = (metrics.adi if model.is_symmetric else metrics.add)(R_e, t_e, R_g, t_g, pts)
    else:
        e_mssd = e_add = math.inf
    e_mspd = metrics.mspd(R_e, t_e, R_g, t_g, K, pts, syms)

    vsd_r = metrics.vsd_recall(e_vsd, s.vsd_thresholds)
    mssd_r = metrics.recall(e_mssd, np.asarray(s.mssd_thresholds) * d)
    mspd_r = metrics.recall(e_mspd, np.asarray(s.mspd_thresholds_px) * (float(width) / 640.0))
    return PairScores(
        e_vsd=e_vsd,
        e_mssd=float(e_mssd),
        e_mspd=float(e_mspd),
        e_add=float(e_add),
        add_type=add_type,
        vsd_recall=vsd_r,
        mssd_recall=mssd_r,
        mspd_recall=mspd_r,
        ar=(vsd_r + mssd_r + mspd_r) / 3.0,
        add_correct=bool(e_add < s.add_threshold * d),
        shortcuts={"vsd_no_sphere_overlap": not projections_overlap, "center_dist_ge_diameter": not spheres_overlap},
    )


def _vsd_windowed(
    model: ObjectEvalModel, T_e: np.ndarray, T_g: np.ndarray, depth: np.ndarray, K: np.ndarray, s: ScoreSettings
) -> np.ndarray:
    """VSD computed on the window covering both renders (exact: pixels outside are in neither mask)."""
    h, w = depth.shape
    boxes = [model.scene.image_box(T, K, w, h) for T in (T_e, T_g)]
    live = [b for b in boxes if b[2] > b[0] and b[3] > b[1]]
    if not live:
        return np.ones(len(s.vsd_taus))
    u0, v0 = min(b[0] for b in live), min(b[1] for b in live)
    u1, v1 = max(b[2] for b in live), max(b[3] for b in live)
    renders = []
    for T, (bu0, bv0, bu1, bv1) in zip((T_e, T_g), boxes):
        d = np.zeros((v1 - v0, u1 - u0), dtype=np.float32)  # each pose is cast only in its own box
        if bu1 > bu0 and bv1 > bv0:
            d[bv0 - v0 : bv1 - v0, bu0 - u0 : bu1 - u0] = model.scene.depth_in_box(T, K, (bu0, bv0, bu1, bv1))
        renders.append(d)
    return metrics.vsd_from_depths(
        depth[v0:v1, u0:u1],
        renders[0],
        renders[1],
        K,
        s.vsd_delta_mm,
        s.vsd_taus,
        s.vsd_normalized_by_diameter,
        model.diameter_mm,
        s.vsd_cost_type,
        origin_uv=(u0, v0),
    )


def summarise(scores: list[PairScores]) -> dict:
    """Mean scores in percent: ``AR, AR_VSD, AR_MSSD, AR_MSPD, ADD`` (ADD(S)-0.1d), plus ``n_pairs, n_failed``.

    AR is the mean of the three average recalls, as BOP'19. Failed pairs count as 0.
    """
    n = len(scores)
    if n == 0:
        raise HoryonInputError("summarise: no pair scores to summarise")
    vsd = 100.0 * float(np.mean([p.vsd_recall for p in scores]))
    mssd_ = 100.0 * float(np.mean([p.mssd_recall for p in scores]))
    mspd_ = 100.0 * float(np.mean([p.mspd_recall for p in scores]))
    return {
        "AR": (vsd + mssd_ + mspd_) / 3.0,
        "AR_VSD": vsd,
        "AR_MSSD": mssd_,
        "AR_MSPD": mspd_,
        "ADD": 100.0 * float(np.mean([p.add_correct for p in scores])),
        "n_pairs": n,
        "n_failed": int(sum(p.is_failed for p in scores)),
    }
