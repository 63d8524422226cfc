"""The pictures people look at: pose overlay (the paper's Fig. 3), matches, masks.

Poses: ``T_a2q_m`` is T_A→Q with translation in metres (as :class:`~horyon.core.contracts.PoseEstimate`),
``T_a_m2c_mm`` the object model's pose in the anchor camera in mm (BOP), meshes in mm.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from horyon.geometry.camera import backproject_depth_map, project_points, transform_points
from horyon.geometry.crop import SquareCrop, full_crop, square_crop_from_box
from horyon.io.images import write_png
from horyon.core.contracts import PoseEstimate
from horyon.core.units import pose_m_to_mm
from horyon.core.mesh import Mesh
from horyon.render.raycast import Renderer
from horyon.core.frame import RGBDFrame
from horyon.viz.draw import CYAN, GREEN, RED, YELLOW, coordinate_colours, darken, label, side_by_side, splat_points, tint_mask

MAX_LINES = 300


def render_model_coordinates(mesh_mm: Mesh, T_m2c_mm: np.ndarray, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
    """Render the mesh into the frame's camera; return (H, W) bool hit mask and (H, W, 3) model coords (mm)."""
    out = Renderer(frame.width, frame.height).render([mesh_mm], [T_m2c_mm], frame.intrinsics.K)
    hit = out.object_index >= 0
    tri = mesh_mm.vertices[mesh_mm.faces[out.face_index[hit]]]  # (M, 3 corners, 3)
    b1, b2 = out.barycentric[hit, 0:1], out.barycentric[hit, 1:2]
    coords = np.zeros((frame.height, frame.width, 3))
    coords[hit] = (1.0 - b1 - b2) * tri[:, 0] + b1 * tri[:, 1] + b2 * tri[:, 2]
    return hit, coords


def _overlay_mesh(query: RGBDFrame, T_a2q_m: np.ndarray, mesh_mm: Mesh, T_a_m2c_mm: np.ndarray) -> np.ndarray:
    T_q = pose_m_to_mm(T_a2q_m) @ np.asarray(T_a_m2c_mm, dtype=np.float64)
    hit, coords = render_model_coordinates(mesh_mm, T_q, query)
    image = darken(query.rgb)
    lo, hi = mesh_mm.vertices.min(axis=0), mesh_mm.vertices.max(axis=0)
    image[hit] = coordinate_colours(coords[hit], lo, hi)
    return image


def _overlay_points(query: RGBDFrame, T_a2q_m: np.ndarray, points_a_m: np.ndarray) -> np.ndarray:
    image = darken(query.rgb)
    if len(points_a_m) == 0:
        return image
    colours = coordinate_colours(points_a_m)
    pts_q = transform_points(T_a2q_m, points_a_m)
    front = pts_q[:, 2] > 1e-6
    uv = project_points(pts_q[front], query.intrinsics.K)
    return splat_points(image, uv, pts_q[front, 2], colours[front], radius_px=1)


def anchor_object_points(anchor: RGBDFrame, mask: np.ndarray | None, box_xywh=None) -> np.ndarray:
    """(N, 3) anchor-camera points (m) of the object: inside ``mask``, else inside ``box_xywh``, else all."""
    region = None
    if mask is not None:
        region = mask.astype(bool)
    elif box_xywh is not None:
        x, y, w, h = (int(round(v)) for v in box_xywh)
        region = np.zeros(anchor.depth_m.shape, dtype=bool)
        region[max(y, 0) : max(y + h, 0), max(x, 0) : max(x + w, 0)] = True
    pts, _ = backproject_depth_map(anchor.depth_m, anchor.intrinsics.K, region)
    return pts


def pose_overlay(
    anchor: RGBDFrame,
    query: RGBDFrame,
    estimate: PoseEstimate,
    model_mesh_mm: Mesh | None = None,
    T_a_m2c_mm: np.ndarray | None = None,
    T_gt_a2q_m: np.ndarray | None = None,
    anchor_mask: np.ndarray | None = None,
) -> np.ndarray:
    """The object, coloured by its 3D coordinates, drawn into the darkened query image.

    With ``model_mesh_mm`` and ``T_a_m2c_mm`` the mesh is rendered at T_A→Q · T_A; otherwise the
    anchor's masked point cloud is transformed and projected. Left panel: the estimate; right panel
    (when ``T_gt_a2q_m`` is given): ground truth, coloured the same way.
    """
    use_mesh = model_mesh_mm is not None and T_a_m2c_mm is not None
    if use_mesh:
        draw = lambda T: _overlay_mesh(query, T, model_mesh_mm, T_a_m2c_mm)  # noqa: E731
    else:
        mask = anchor_mask if anchor_mask is not None else estimate.mask_anchor
        box = estimate.boxes[0] if estimate.boxes else None
        points = anchor_object_points(anchor, mask, box)
        draw = lambda T: _overlay_points(query, T, points)  # noqa: E731
    box_q = estimate.boxes[1] if estimate.boxes else None
    if estimate.success:
        left = label(with_inset(draw(estimate.T_a2q_m), box_q), f"estimate ({estimate.n_inliers}/{estimate.n_matches} inliers)", GREEN)
    else:
        left = label(darken(query.rgb), f"failed: {estimate.reason}"[:90], RED)
    if T_gt_a2q_m is None:
        return left
    right = with_inset(draw(np.asarray(T_gt_a2q_m, dtype=np.float64)), box_q)
    return side_by_side(left, label(right, "ground truth", YELLOW))


def with_inset(image: np.ndarray, box_xywh, fraction: float = 0.4) -> np.ndarray:
    """Add a magnified view of ``box_xywh`` (×1.5 margin) in the bottom-right corner, outlined in white."""
    if box_xywh is None:
        return image
    H, W = image.shape[:2]
    size = int(min(H, W) * fraction)
    crop = square_crop_from_box(box_xywh, size, (W, H), margin=1.5, border="shift")
    if crop.scale <= 1.2:  # the object is already large: nothing to magnify
        return image
    out = image.copy()
    x0, y0 = int(round(crop.x0)), int(round(crop.y0))
    side = int(round(crop.side))
    cv2.rectangle(out, (x0, y0), (x0 + side, y0 + side), (255, 255, 255), 1)
    out[H - size - 2 : H, W - size - 2 : W] = 255
    out[H - size :, W - size :] = crop.apply(image, "linear")
    return out


def _zoom_crop(frame: RGBDFrame, box_xywh, size_px: int) -> SquareCrop:
    """The square window shown for a view: around its box (×1.6) when known, else the whole image."""
    if box_xywh is None:
        return full_crop((frame.width, frame.height), size_px)
    return square_crop_from_box(box_xywh, size_px, (frame.width, frame.height), margin=1.6, border="shift")


def matches_picture(
    anchor: RGBDFrame, query: RGBDFrame, estimate: PoseEstimate, max_lines: int = MAX_LINES, size_px: int = 480
) -> np.ndarray:
    """Anchor | query side by side, zoomed on the object boxes, with match lines: inliers green and opaque,
    outliers faint red (dense matching has far more outliers than inliers: drawn alike they hide them).
    At most ``max_lines`` inliers and a third of that of outliers, drawn at random."""
    boxes = estimate.boxes or (None, None)
    crop_a, crop_q = _zoom_crop(anchor, boxes[0], size_px), _zoom_crop(query, boxes[1], size_px)
    gap = 4
    canvas = side_by_side(crop_a.apply(anchor.rgb, "linear"), crop_q.apply(query.rgb, "linear"), gap_px=gap)
    if estimate.matches_anchor_uv is None or len(estimate.matches_anchor_uv) == 0:
        return label(canvas, f"no matches: {estimate.reason}"[:90], RED)
    # pixel centres → crop pixel-centre coordinates for OpenCV drawing
    pa = crop_a.full_to_crop(np.asarray(estimate.matches_anchor_uv, dtype=np.float64) + 0.5)
    pq = crop_q.full_to_crop(np.asarray(estimate.matches_query_uv, dtype=np.float64) + 0.5) + [size_px + gap, 0]
    inl = np.zeros(len(pa), bool) if estimate.inliers is None else np.asarray(estimate.inliers, bool)
    rng = np.random.default_rng(0)
    inliers, outliers = np.flatnonzero(inl), np.flatnonzero(~inl)
    inliers = rng.permutation(inliers)[:max_lines]
    outliers = rng.permutation(outliers)[: max(1, max_lines // 3)]

    def draw(img: np.ndarray, idx: np.ndarray, colour: tuple) -> None:
        for i in idx:  # drawing only: a bounded number of lines
            a, q = tuple(int(v) for v in pa[i]), tuple(int(v) for v in pq[i])
            cv2.line(img, a, q, colour, 1, cv2.LINE_AA)
            cv2.circle(img, a, 2, colour, -1)
            cv2.circle(img, q, 2, colour, -1)

    faint = canvas.copy()
    draw(faint, outliers, RED)
    canvas = cv2.addWeighted(faint, 0.3, canvas, 0.7, 0.0)
    draw(canvas, inliers, GREEN)
    shown = f" ({len(inliers)} inliers, {len(outliers)} faint outliers drawn)"
    return label(canvas, f"{int(inl.sum())} inliers / {len(pa)} matches{shown}", GREEN if estimate.success else RED)


def masks_picture(anchor: RGBDFrame, query: RGBDFrame, mask_anchor: np.ndarray, mask_query: np.ndarray, title: str) -> np.ndarray:
    """Anchor | query with their object masks tinted and outlined."""
    return label(side_by_side(tint_mask(anchor.rgb, mask_anchor, CYAN), tint_mask(query.rgb, mask_query, CYAN)), title)


def save_pair_pictures(
    out_dir: str | Path,
    pair_id: int | str,
    anchor: RGBDFrame,
    query: RGBDFrame,
    estimate: PoseEstimate,
    model_mesh_mm: Mesh | None = None,
    T_a_m2c_mm: np.ndarray | None = None,
    T_gt_a2q_m: np.ndarray | None = None,
    anchor_mask: np.ndarray | None = None,
    query_mask: np.ndarray | None = None,
) -> list[Path]:
    """Write ``{pair}_overlay.png``, ``{pair}_matches.png`` and (when masks are known) ``{pair}_masks.png``.

    Masks drawn: the method's predicted masks when it has them, else the given ``anchor_mask``/``query_mask``.
    Returns the written paths.
    """
    out_dir = Path(out_dir)
    stem = f"{pair_id:06d}" if isinstance(pair_id, (int, np.integer)) else str(pair_id)
    written = []
    overlay = pose_overlay(anchor, query, estimate, model_mesh_mm, T_a_m2c_mm, T_gt_a2q_m, anchor_mask)
    for name, image in (("overlay", overlay), ("matches", matches_picture(anchor, query, estimate))):
        path = out_dir / f"{stem}_{name}.png"
        write_png(path, image)
        written.append(path)
    if estimate.mask_anchor is not None and estimate.mask_query is not None:
        masks = masks_picture(anchor, query, estimate.mask_anchor, estimate.mask_query, "predicted masks")
    elif anchor_mask is not None and query_mask is not None:
        masks = masks_picture(anchor, query, anchor_mask, query_mask, "given masks")
    else:
        masks = None
    if masks is not None:
        path = out_dir / f"{stem}_masks.png"
        write_png(path, masks)
        written.append(path)
    return written
