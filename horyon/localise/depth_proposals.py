"""Class-agnostic object proposals from depth: what stands on the support plane, cut at depth edges.

On a tabletop an object is a compact 3D segment on a plane. Steps, per view:

1. back-project every ``plane_stride``-th pixel with depth and fit the dominant plane by seeded
   RANSAC (:func:`support_plane`), oriented so that the camera lies above it;
2. the height of every pixel above that plane (metres);
3. foreground: heights in ``[min_height_m, max_height_m]``, minus pixels on a depth edge (a
   jump of more than ``depth_jump_m`` to a 4-neighbour), which separates touching objects;
4. 4-connected components of the foreground with at least ``min_area_fraction`` of the image's
   pixels are the proposals.

Nothing here knows the prompt: the text-conditioned localiser scores the proposals
(:mod:`horyon.localise.self_localise`). Without depth, or without a plane that carries at least
``min_plane_fraction`` of the depth pixels, there are no proposals and the caller falls back to
the heat map alone.

Cost: one RANSAC (200 hypotheses scored on 4096 points, one refit over about H·W/4 points: a few
tens of ms at 640×480) and image-sized numpy/OpenCV passes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from horyon.errors import HoryonInputError


@dataclass
class DepthProposalOptions:
    """Parameters of the proposals (lengths in metres; areas as a share of the image)."""

    plane_threshold_m: float = 0.006
    plane_iterations: int = 200
    plane_stride: int = 2
    min_plane_fraction: float = 0.2
    min_height_m: float = 0.008
    max_height_m: float = 0.5
    depth_jump_m: float = 0.02
    min_area_fraction: float = 0.0005
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_height_m < self.max_height_m:
            raise HoryonInputError(f"depth proposals: need 0 ≤ min_height_m < max_height_m, got {self.min_height_m}, {self.max_height_m}")
        if self.plane_stride < 1 or self.plane_iterations < 1:
            raise HoryonInputError("depth proposals: plane_stride and plane_iterations must be ≥ 1")


@dataclass
class DepthProposals:
    """Proposals of one view: ``labels`` (H, W) int32 (0 = none, k = proposal k, k = 1…n), their
    boxes (x, y, w, h) in pixels (``boxes_xywh[k − 1]``), areas in pixels, and the support plane
    ``(n, d)`` with ``n·X + d`` the height (m) of a camera-frame point X (None: no plane found)."""

    labels: np.ndarray
    boxes_xywh: list[tuple[int, int, int, int]]
    areas_px: np.ndarray
    plane: np.ndarray | None

    def __len__(self) -> int:
        return len(self.boxes_xywh)


def back_project(depth_m: np.ndarray, K: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) in metres of the pixels with depth, on a ``stride`` grid, and
    their (N, 2) integer pixel coordinates (x, y). Pixel centres are at integer + 0.5."""
    d = depth_m[::stride, ::stride]
    ys, xs = np.nonzero(d > 0)
    z = d[ys, xs].astype(np.float64)
    xs, ys = xs * stride, ys * stride
    X = (xs + 0.5 - K[0, 2]) * z / K[0, 0]
    Y = (ys + 0.5 - K[1, 2]) * z / K[1, 1]
    return np.stack([X, Y, z], 1), np.stack([xs, ys], 1)


def support_plane(points_m: np.ndarray, options: DepthProposalOptions = DepthProposalOptions()) -> np.ndarray | None:
    """(4,) plane ``(nx, ny, nz, d)`` with unit n and the camera (origin) on its positive side, or
    None when fewer than ``min_plane_fraction`` of the points lie on the best plane.

    RANSAC, written here because Open3D's ``segment_plane`` runs its hypotheses on several threads
    and, seeded or not, does not always return the same plane for the same depth: ``plane_iterations``
    planes through three points drawn from ``seed`` are counted on a fixed subset of at most 4096
    points; the best one's inliers (within ``plane_threshold_m``) among all points are refitted by
    least squares (the normal is their covariance's least eigenvector)."""
    points_m = np.asarray(points_m, np.float64)
    if len(points_m) < 3:
        return None
    rng = np.random.default_rng(options.seed)
    triples = points_m[rng.integers(0, len(points_m), (options.plane_iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    good = length > 1e-12
    if not good.any():
        return None
    normals = normals[good] / length[good, None]
    offsets = -(normals * triples[good, 0]).sum(1)
    sample = points_m[rng.choice(len(points_m), min(4096, len(points_m)), replace=False)]
    votes = (np.abs(sample @ normals.T + offsets) <= options.plane_threshold_m).sum(0)
    best = int(np.argmax(votes))
    inliers = points_m[np.abs(points_m @ normals[best] + offsets[best]) <= options.plane_threshold_m]
    if len(inliers) < max(3, options.min_plane_fraction * len(points_m)):
        return None
    centre = inliers.mean(0)
    normal = np.linalg.eigh(np.cov(inliers.T))[1][:, 0]
    plane = np.append(normal, -normal @ centre)
    return plane if plane[3] > 0 else -plane


def height_above_plane(depth_m: np.ndarray, K: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(H, W) float32 height in metres of each pixel's surface point above ``plane`` (NaN without depth)."""
    H, W = depth_m.shape
    u = (np.arange(W, dtype=np.float64) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(H, dtype=np.float64) + 0.5 - K[1, 2]) / K[1, 1]
    # n·(z·[u, v, 1]) + d, one ray per pixel
    along_ray = plane[0] * u[None, :] + plane[1] * v[:, None] + plane[2]
    h = depth_m * along_ray + plane[3]
    return np.where(depth_m > 0, h, np.nan).astype(np.float32)


def depth_edges(depth_m: np.ndarray, jump_m: float) -> np.ndarray:
    """(H, W) bool: pixels whose depth differs by more than ``jump_m`` from a 4-neighbour's."""
    d = depth_m.astype(np.float32)
    edge = np.zeros(d.shape, bool)
    dx = np.abs(np.diff(d, axis=1)) > jump_m
    dy = np.abs(np.diff(d, axis=0)) > jump_m
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:] |= dy
    edge[:-1] |= dy
    return edge


def depth_proposals(depth_m: np.ndarray, K: np.ndarray, options: DepthProposalOptions = DepthProposalOptions()) -> DepthProposals:
    """The proposals of one view (see the module doc). ``depth_m`` (H, W) z-depth in metres, 0 = none;
    ``K`` 3×3 pixel intrinsics."""
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise HoryonInputError(f"depth proposals: depth must be (H, W), got {depth_m.shape}")
    H, W = depth_m.shape
    empty = DepthProposals(np.zeros((H, W), np.int32), [], np.zeros(0, np.int64), None)
    K = np.asarray(K, np.float64)
    points, _ = back_project(depth_m, K, options.plane_stride)
    plane = support_plane(points, options)
    if plane is None:
        return empty
    with np.errstate(invalid="ignore"):
        h = height_above_plane(depth_m, K, plane)
        fg = (h >= options.min_height_m) & (h <= options.max_height_m)
    fg &= ~depth_edges(depth_m, options.depth_jump_m)
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4)
    keep = np.nonzero(stats[1:, cv2.CC_STAT_AREA] >= options.min_area_fraction * H * W)[0] + 1
    relabel = np.zeros(n, np.int32)
    relabel[keep] = np.arange(1, len(keep) + 1)
    keys = (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
    boxes = [tuple(int(stats[k, c]) for c in keys) for k in keep]
    return DepthProposals(relabel[labels], boxes, stats[keep, cv2.CC_STAT_AREA].astype(np.int64), plane)


def region_extents_m(depth_m: np.ndarray, K: np.ndarray, labels: np.ndarray, n: int, plane: np.ndarray) -> np.ndarray:
    """(n, 4) metric size of the proposals 1…n of ``labels``: the highest and the mean height of
    their pixels above ``plane`` and the two extents of their footprint on it (√12 standard
    deviations along each principal axis: the sides of a uniformly seen rectangle), all in metres.

    What a camera sees of an object is scale-free in pixels; these say how big it is."""
    P, xy = back_project(np.where(labels > 0, depth_m, 0), K)
    li = labels[xy[:, 1], xy[:, 0]].astype(np.int64)
    normal = plane[:3]
    height = P @ normal + plane[3]
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    a, b = P @ e1, P @ e2
    count = np.maximum(np.bincount(li, minlength=n + 1)[1:], 1).astype(np.float64)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.bincount(li, v, minlength=n + 1)[1:] / count

    top = np.zeros(n + 1)
    np.maximum.at(top, li, height)
    ma, mb = mean(a), mean(b)
    caa, cbb, cab = mean(a * a) - ma**2, mean(b * b) - mb**2, mean(a * b) - ma * mb
    half_trace, det = (caa + cbb) / 2, caa * cbb - cab**2
    root = np.sqrt(np.maximum(half_trace**2 - det, 0.0))
    major, minor = (np.sqrt(12.0) * np.sqrt(np.maximum(half_trace + s * root, 0.0)) for s in (1, -1))
    return np.stack([top[1:], mean(height), major, minor], 1)


def proposal_descriptors(scorer: Any, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, props: DepthProposals) -> np.ndarray:
    """(P, D) region-scorer descriptors of a view's proposals, with their metric extents when the
    scorer's config asks for ``geometry`` (:class:`~horyon.model.region_scorer.RegionScorer`)."""
    extents = None
    if scorer.config.geometry:
        extents = region_extents_m(depth_m, K, props.labels, len(props), props.plane)
    return scorer.descriptors(rgb, props.labels, len(props), extents)
