"""``register``: rigid transform from corresponding 3D points, with input checks and failure reasons."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from horyon.errors import HoryonInputError
from horyon.registration.cliques import CliqueOptions, clique_register
from horyon.registration.kabsch import residuals_m, to_pose, weighted_kabsch
from horyon.registration.ransac import RansacOptions, ransac_register
from horyon.registration.result import RegistrationResult
from horyon.registration.sc2 import SC2Options, sc2_register

#: Registration methods and their options dataclasses (None: takes none).
OPTIONS: dict[str, type | None] = {"kabsch": None, "ransac": RansacOptions, "sc2": SC2Options, "cliques": CliqueOptions}
METHODS = tuple(OPTIONS)
# Relative spread below which points count as collinear (second / first singular value).
COLLINEAR_RATIO = 1e-3


def _as_points(x: np.ndarray | torch.Tensor, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x.detach()
    else:
        try:
            t = torch.as_tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise HoryonInputError(f"{name}: expected an (N, 3) array of numbers, got {type(x).__name__}") from exc
    if t.ndim != 2 or t.shape[1] != 3:
        raise HoryonInputError(f"{name}: expected shape (N, 3), got {tuple(t.shape)}")
    if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
        raise HoryonInputError(f"{name}: expected a real-valued array, got dtype {t.dtype}")
    return t.to(torch.float64)


def _as_weights(weights: np.ndarray | torch.Tensor, n: int) -> torch.Tensor:
    try:
        w = weights.detach() if isinstance(weights, torch.Tensor) else torch.as_tensor(np.asarray(weights, dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise HoryonInputError(f"weights: expected ({n},) non-negative numbers, got {type(weights).__name__}") from exc
    if tuple(w.shape) != (n,):
        raise HoryonInputError(f"weights: expected shape ({n},), got {tuple(w.shape)}")
    w = w.to(torch.float64)
    if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
        raise HoryonInputError("weights must be finite and non-negative")
    return w


def _collinear(points: torch.Tensor) -> bool:
    """True when (M, 3) points lie on a line (or coincide): the rotation about it is undetermined."""
    if points.shape[0] < 3:
        return True
    s = torch.linalg.svdvals(points - points.mean(0, keepdim=True))
    return bool(s[0] <= 1e-12 or s[1] <= COLLINEAR_RATIO * s[0])


def _make_options(method: str, options: dict, given: object = None):
    cls = OPTIONS[method]
    if given is not None:
        if options or not isinstance(given, cls or type(None)):
            raise HoryonInputError(f"register(method={method!r}): options must be one {getattr(cls, '__name__', 'None')}, got {given!r} and {sorted(options)}")
        return given
    if cls is None:
        if options:
            raise HoryonInputError(f"register(method='kabsch') takes no options, got {sorted(options)}")
        return None
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise HoryonInputError(f"register(method={method!r}): unknown options {unknown}; valid: {sorted(names)}")
    return cls(**options)


def register(
    points_a: np.ndarray | torch.Tensor,
    points_q: np.ndarray | torch.Tensor,
    method: str = "sc2",
    inlier_threshold_m: float = 0.005,
    weights: np.ndarray | torch.Tensor | None = None,
    seed: int = 0,
    min_inliers: int | None = None,
    options: SC2Options | RansacOptions | CliqueOptions | None = None,
    **option_values,
) -> RegistrationResult:
    """Estimate the rigid transform mapping ``points_a`` onto ``points_q``.

    Args:
        points_a: (N, 3) points in metres (numpy or torch; torch tensors keep their device,
            so a CUDA tensor runs on the GPU), row i corresponds to row i of ``points_q``.
        points_q: (N, 3) points in metres.
        method: ``"kabsch"`` (least squares on all points, for clean data), ``"ransac"``
            (3-point RANSAC, options in :class:`~horyon.registration.ransac.RansacOptions`),
            ``"sc2"`` (spectral + second-order consistency, options in
            :class:`~horyon.registration.sc2.SC2Options`) or ``"cliques"`` (local cliques of the
            length-consistency graph with an early stop, for 90–99 % outliers; options in
            :class:`~horyon.registration.cliques.CliqueOptions`).
        inlier_threshold_m: a correspondence is an inlier when ``‖R a + t − q‖`` is below this
            (metres; table-top objects need millimetres). Also the default length tolerance.
        weights: optional (N,) non-negative confidences (e.g. match scores) used in every
            least-squares fit; hypotheses are still ranked by inlier count.
        seed: seed of the random choices (RANSAC samples, subsampling of large N).
        min_inliers: fewest inliers for success (default 3 for ``kabsch``, ``min(N, 6)`` otherwise:
            a robust method always explains its own minimal sample, so 3 proves nothing).
        options: the method's options dataclass, or
        **option_values: its fields by name (see the dataclasses above); unknown names raise.

    Returns:
        :class:`RegistrationResult` (with ``sc2``, its distinct runner-up hypotheses in
        ``alternatives``). Degenerate input (fewer than 3 points, non-finite values,
        collinear points, no consistent hypothesis, too few inliers) gives ``success=False`` and
        a ``reason``; only malformed arguments raise :class:`HoryonInputError`.
    """
    if method not in METHODS:
        raise HoryonInputError(f"register: method must be one of {list(METHODS)}, got {method!r}")
    a = _as_points(points_a, "points_a")
    q = _as_points(points_q, "points_q").to(a.device)
    n = a.shape[0]
    if q.shape[0] != n:
        raise HoryonInputError(f"points_a and points_q must have the same length, got {n} and {q.shape[0]}")
    if not (isinstance(inlier_threshold_m, (int, float)) and np.isfinite(inlier_threshold_m) and inlier_threshold_m > 0):
        raise HoryonInputError(f"inlier_threshold_m must be a positive number (metres), got {inlier_threshold_m!r}")
    w = None if weights is None else _as_weights(weights, n).to(a.device)
    opts = _make_options(method, option_values, options)
    if min_inliers is None:
        min_inliers = 3 if method == "kabsch" else min(n, 6)
    min_inliers = max(3, int(min_inliers))

    if n < 3:
        return RegistrationResult.failure(f"fewer than 3 correspondences (got {n})", n, method)
    bad = ~(torch.isfinite(a).all(1) & torch.isfinite(q).all(1))
    if bool(bad.any()):
        return RegistrationResult.failure(f"{int(bad.sum())} of {n} correspondences have NaN/inf coordinates", n, method)
    if _collinear(a) or _collinear(q):
        return RegistrationResult.failure("points are collinear (or coincide): rotation about their line is undetermined", n, method)
    if w is not None and int((w > 0).sum()) < 3:
        return RegistrationResult.failure("fewer than 3 correspondences have positive weight", n, method)

    generator = torch.Generator(device=a.device).manual_seed(int(seed))
    if method == "kabsch":
        R, t = weighted_kabsch(a, q, w)
        n_hyp = 1
    elif method == "ransac":
        R, t, n_hyp = ransac_register(a, q, inlier_threshold_m, w, generator, opts)
    elif method == "sc2":
        R, t, n_hyp = sc2_register(a, q, inlier_threshold_m, w, generator, opts)
    else:
        R, t, n_hyp = clique_register(a, q, inlier_threshold_m, w, generator, opts)
    if R.ndim == 2:
        R, t = R[None], t[None]
    if not (bool(torch.isfinite(R[0]).all()) and bool(torch.isfinite(t[0]).all())):
        return RegistrationResult.failure("no consistent hypothesis: no sample or seed had length-consistent partners (all outliers?)", n, method, n_hypotheses=n_hyp)
    best = _checked(R[0], t[0], a, q, inlier_threshold_m, min_inliers, method, n_hyp)
    if best.success and len(R) > 1:
        others = (_checked(R[k], t[k], a, q, inlier_threshold_m, min_inliers, method, n_hyp) for k in range(1, len(R)))
        best.alternatives = tuple(r for r in others if r.success)
    return best


def _checked(
    R: torch.Tensor, t: torch.Tensor, a: torch.Tensor, q: torch.Tensor, inlier_threshold_m: float, min_inliers: int,
    method: str, n_hyp: int,
) -> RegistrationResult:
    """The result of hypothesis ``(R, t)``: its inliers, or a failure when they are too few or collinear."""
    n = a.shape[0]
    r = residuals_m(R, t, a, q)
    inliers = r < inlier_threshold_m
    n_in = int(inliers.sum())
    inl_np = inliers.cpu().numpy()
    if n_in < min_inliers:
        return RegistrationResult.failure(
            f"too few inliers: {n_in} within {inlier_threshold_m * 1000:.3g} mm (need {min_inliers}; all outliers?)",
            n, method, inl_np, n_hyp,
        )
    if _collinear(a[inliers]):
        return RegistrationResult.failure("inliers are collinear: rotation about their line is undetermined", n, method, inl_np, n_hyp)
    rmse = float(torch.sqrt((r[inliers] ** 2).mean()))
    return RegistrationResult(to_pose(R, t).numpy(), inl_np, True, "", n_in, method, rmse, n_hyp)
