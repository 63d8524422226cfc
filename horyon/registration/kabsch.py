"""Weighted least-squares rigid fits (Kabsch / Umeyama without scale), batched in torch."""

from __future__ import annotations

import torch


def weighted_kabsch(points_a: torch.Tensor, points_q: torch.Tensor, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Rigid ``(R, t)`` minimising ``Σ w_i ‖R a_i + t − q_i‖²``, reflection-safe.

    Args:
        points_a: (..., N, 3) source points.
        points_q: (..., N, 3) target points (same leading shape).
        weights: (..., N) non-negative weights, or None for uniform. A batch entry whose
            weights sum to 0 gives a non-finite result; callers mask such entries.

    Returns:
        R: (..., 3, 3) rotations (det = +1), t: (..., 3) translations, in the points' dtype.
    """
    if weights is None:
        weights = torch.ones(points_a.shape[:-1], dtype=points_a.dtype, device=points_a.device)
    w = weights / weights.sum(-1, keepdim=True)
    mu_a = (w[..., None] * points_a).sum(-2)
    mu_q = (w[..., None] * points_q).sum(-2)
    a = points_a - mu_a[..., None, :]
    q = points_q - mu_q[..., None, :]
    R = rotation_from_covariance((a * w[..., None]).transpose(-1, -2) @ q)  # H = Σ w a qᵀ
    t = mu_q - (R @ mu_a[..., None])[..., 0]
    return R, t


def rotation_from_covariance(H: torch.Tensor) -> torch.Tensor:
    """The rotation (det = +1) R maximising ``tr(R H)`` for (..., 3, 3) cross-covariances
    ``H = Σ w (a − μ_a)(q − μ_q)ᵀ``: ``V diag(1, 1, d) Uᵀ`` from ``H = U S Vᵀ``, d = sign det(V Uᵀ)."""
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.ones(H.shape[:-1], dtype=H.dtype, device=H.device)
    D = torch.cat([D[..., :2], d[..., None]], dim=-1)
    return (V * D[..., None, :]) @ U.transpose(-1, -2)


def residuals_m(R: torch.Tensor, t: torch.Tensor, points_a: torch.Tensor, points_q: torch.Tensor) -> torch.Tensor:
    """‖R a + t − q‖ for hypotheses (K, 3, 3), (K, 3) over points (N, 3) → (K, N); unbatched R gives (N,)."""
    return torch.linalg.vector_norm(_moved_minus_target(R, t, points_a.T, points_q.T), dim=-2)


def _moved_minus_target(R: torch.Tensor, t: torch.Tensor, a_cols: torch.Tensor, q_cols: torch.Tensor) -> torch.Tensor:
    """``R a + t − q`` as (…, 3, N) for points given as (3, N) columns: with the coordinates in rows
    the product is one matrix multiply per hypothesis, several times faster on the CPU than (K, N, 3)."""
    return (R @ a_cols).add_(t[..., None]).sub_(q_cols)


def to_pose(R: torch.Tensor, t: torch.Tensor) -> "torch.Tensor":
    """(3, 3), (3,) → (4, 4) float64 tensor on the CPU."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R.detach().to("cpu", torch.float64)
    T[:3, 3] = t.detach().to("cpu", torch.float64)
    return T


def count_inliers(R: torch.Tensor, t: torch.Tensor, points_a: torch.Tensor, points_q: torch.Tensor, threshold_m: float, chunk: int | None = None) -> torch.Tensor:
    """Inlier counts of hypotheses (K, 3, 3), (K, 3) over (N, 3) points → (K,) long.

    Computed in the points' dtype (pass float32 points for speed: ~0.1 µm at 1 m), in chunks of
    hypotheses so memory stays about 2²⁰ residuals at a time.
    """
    n = points_a.shape[0]
    chunk = chunk or max(1, (1 << 20) // max(n, 1))
    R = R.to(points_a.dtype)
    t = t.to(points_a.dtype)
    a_cols, q_cols = points_a.T.contiguous(), points_q.T.contiguous()
    thr2 = threshold_m**2
    counts = [
        (_moved_minus_target(R[i : i + chunk], t[i : i + chunk], a_cols, q_cols).square_().sum(1) < thr2).sum(-1)
        for i in range(0, R.shape[0], chunk)
    ]
    return torch.cat(counts) if counts else torch.zeros(0, dtype=torch.long, device=points_a.device)


#: Anchor points (evenly strided) whose mean displacement tells two hypotheses apart.
PROBES = 64


def probe_points(points, count: int = PROBES):
    """At most ``count`` of (N, 3) points (numpy or torch), evenly strided: the points whose mean
    displacement under two poses tells the poses apart (:func:`distinct_best`)."""
    return points[:: max(1, len(points) // count)][:count]


def distinct_best(
    R: torch.Tensor, t: torch.Tensor, counts: torch.Tensor, probes: torch.Tensor, min_shift_m: float, k: int
) -> list[int]:
    """Indices of up to ``k`` hypotheses (K, 3, 3), (K, 3): the most inliers first, then each next
    best whose mean displacement of ``probes`` (P, 3) from every one chosen before exceeds
    ``min_shift_m`` (metres). Ties in ``counts`` go to the lower index, so ``k = 1`` is the argmax."""
    order = torch.argsort(counts, descending=True, stable=True)
    moved = (probes.to(R.dtype) @ R[order].transpose(1, 2)) + t[order][:, None, :]  # (K, P, 3)
    alive = torch.ones(len(order), dtype=torch.bool, device=R.device)
    chosen: list[int] = []
    while len(chosen) < k and bool(alive.any()):
        i = int(torch.nonzero(alive)[0])
        chosen.append(int(order[i]))
        alive &= torch.linalg.vector_norm(moved - moved[i], dim=-1).mean(1) > min_shift_m
    return chosen


def refine(
    R: torch.Tensor,
    t: torch.Tensor,
    points_a: torch.Tensor,
    points_q: torch.Tensor,
    threshold_m: float,
    weights: torch.Tensor | None = None,
    iterations: int = 20,
    robust: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-fit hypotheses ``(R, t)``, (K, 3, 3) and (K, 3) or one (3, 3) and (3,), on their inliers, repeatedly.

    Each iteration takes the inliers (residual < ``threshold_m``) of a hypothesis's current fit and
    solves a weighted Kabsch on them: weights ``w_i / (1 + (r_i / threshold)²)`` when ``robust``
    (iteratively reweighted least squares, Cauchy-like), plain ``w_i`` otherwise. A hypothesis
    stops when its inlier set no longer changes, and keeps its current fit when fewer than 3
    inliers remain or the new fit is not finite. All K are refined together, each as if alone.

    Cost: every iteration is two matrix products over the N points, one for the residuals and one
    for the weighted moments (means and ``Σ w a qᵀ`` of both clouds, centred on their means once,
    so the covariance keeps float64 precision), then a 3×3 SVD per hypothesis.
    """
    single = R.dim() == 2
    R, t = R.reshape(-1, 3, 3).clone(), t.reshape(-1, 3).clone()  # written in place below; the caller's stay
    a_cols, q_cols = points_a.T.contiguous(), points_q.T.contiguous()
    centre_a, centre_q = points_a.mean(0), points_q.mean(0)
    a, q = points_a - centre_a, points_q - centre_q
    moments = torch.cat([(a[:, :, None] * q[:, None, :]).reshape(-1, 9), a, q], dim=1)  # (N, 15): a qᵀ, a, q
    thr2 = threshold_m * threshold_m
    active = torch.ones(len(R), dtype=torch.bool, device=R.device)
    previous = torch.zeros((len(R), points_a.shape[0]), dtype=torch.bool, device=R.device)
    for step in range(iterations):
        idx = torch.nonzero(active).squeeze(1)
        if len(idx) == 0:
            break
        r2 = _moved_minus_target(R[idx], t[idx], a_cols, q_cols).square_().sum(1)  # (k, N) squared residuals
        inl = r2 < thr2
        stop = inl.sum(1) < 3
        if step > 0:
            stop |= (inl == previous[idx]).all(1)
        previous[idx] = inl
        w = inl.to(points_a.dtype)
        if robust:
            w = w / (1.0 + r2 / thr2)
        if weights is not None:
            w = w * weights
        total = w.sum(1)
        stop |= total <= 0
        fit, m = idx[~stop], (w[~stop] / total[~stop, None]) @ moments
        active[idx[stop]] = False
        if len(fit) == 0:
            break
        mu_a, mu_q = m[:, 9:12], m[:, 12:]
        R_new = rotation_from_covariance(m[:, :9].reshape(-1, 3, 3) - mu_a[:, :, None] * mu_q[:, None, :])
        t_new = mu_q + centre_q - (R_new @ (mu_a + centre_a)[..., None])[..., 0]
        finite = torch.isfinite(R_new).flatten(1).all(1) & torch.isfinite(t_new).all(1)
        R[fit[finite]], t[fit[finite]] = R_new[finite], t_new[finite]
        active[fit[~finite]] = False
    return (R[0], t[0]) if single else (R, t)


def fit_sets(
    points_a: torch.Tensor, points_q: torch.Tensor, members: torch.Tensor, set_weights: torch.Tensor, weights: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted Kabsch per consensus set, all sets at once.

    Args:
        members: (K, m) long indices into the N correspondences.
        set_weights: (K, m) non-negative weights inside each set (0 = not a member).
        weights: optional (N,) correspondence confidences, multiplied in.

    Returns:
        R (K, 3, 3), t (K, 3) and (K,) bool usable: at least 3 weighted members and a finite fit.
    """
    w = set_weights.to(points_a.dtype)
    if weights is not None:
        w = w * weights[members]
    usable = (w > 0).sum(1) >= 3
    R, t = weighted_kabsch(points_a[members], points_q[members], torch.where(usable[:, None], w, torch.ones_like(w)))
    usable &= torch.isfinite(R).flatten(1).all(1) & torch.isfinite(t).all(1)
    return R, t, usable
