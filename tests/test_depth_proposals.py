"""Depth proposals: objects standing on a support plane, separated at depth edges; none without a plane."""

from __future__ import annotations

import numpy as np
import pytest

from horyon.errors import HoryonInputError
from horyon.localise.depth_proposals import (
    DepthProposalOptions, back_project, depth_edges, depth_proposals, height_above_plane, region_extents_m,
    support_plane,
)
from horyon.localise.scoring import box_iou_xywh

K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
H, W = 240, 320


def tilted_table(boxes: list[tuple[int, int, int, int, float]]) -> np.ndarray:
    """Depth (m) of a table seen from above at an angle (the plane n·X + d = 0 with n = (0, −0.6, −0.8),
    d = 0.64: z = 0.8 m at the image centre), with fronto-parallel blocks (x, y, w, h, depth in m
    in front of the table at the block's bottom row) pasted on it."""
    v = (np.arange(H, dtype=np.float64)[:, None] + 0.5 - K[1, 2]) / K[1, 1]
    depth = np.broadcast_to(0.64 / (0.6 * v + 0.8), (H, W)).copy()
    for x, y, w, h, height in boxes:
        depth[y:y + h, x:x + w] = depth[y + h - 1, x] - height
    return depth.astype(np.float32)


def test_two_blocks_on_a_table_are_two_proposals():
    blocks = [(40, 100, 50, 60, 0.05), (200, 80, 60, 90, 0.08)]
    props = depth_proposals(tilted_table(blocks), K)
    assert len(props) == 2 and props.plane is not None
    for x, y, w, h, _ in blocks:
        assert max(box_iou_xywh(b, (x, y, w, h)) for b in props.boxes_xywh) > 0.8
    assert props.labels.max() == 2 and (props.areas_px > 0).all()


def test_touching_blocks_are_cut_at_the_depth_edge():
    # side by side, 5 cm apart in depth: the edge between them separates the two
    props = depth_proposals(tilted_table([(60, 80, 60, 80, 0.03), (120, 80, 60, 80, 0.08)]), K)
    assert len(props) == 2


def test_plane_alone_or_no_depth_gives_nothing():
    assert len(depth_proposals(tilted_table([]), K)) == 0
    none = depth_proposals(np.zeros((H, W), np.float32), K)
    assert len(none) == 0 and none.plane is None and none.labels.shape == (H, W)


def test_region_extents_are_metric_and_independent_of_distance():
    # a fronto-parallel plane (height = distance − z) and a 10 cm-high, 21.6 × 10.8 cm patch in front
    # of it, seen from 1 m and from 2 m: the same metres from about a quarter of the pixels
    sizes = []
    for distance in (1.0, 2.0):
        z = distance - 0.1
        w_px, h_px = round(0.216 * K[0, 0] / z), round(0.108 * K[1, 1] / z)
        depth = np.full((H, W), distance, np.float32)
        depth[60:60 + h_px, 80:80 + w_px] = z
        labels = np.zeros((H, W), np.int32)
        labels[60:60 + h_px, 80:80 + w_px] = 1
        top, mean_h, major, minor = region_extents_m(depth, K, labels, 1, np.array([0.0, 0.0, -1.0, distance]))[0]
        assert top == pytest.approx(0.1, abs=1e-5) and mean_h == pytest.approx(0.1, abs=1e-5)
        sizes.append((major, minor))
    for major, minor in sizes:
        assert major == pytest.approx(0.216, rel=0.03) and minor == pytest.approx(0.108, rel=0.03)


def test_plane_fit_orientation_and_heights():
    depth = tilted_table([(40, 100, 50, 60, 0.05)])
    plane = support_plane(back_project(depth, K, 2)[0])
    assert plane is not None and plane[3] > 0  # the camera is above the table
    h = height_above_plane(depth, K, plane)
    assert abs(float(np.nanmedian(h[:50]))) < 0.002  # table rows far from the block
    assert float(np.nanmedian(h[100:160, 40:90])) > 0.02


def test_depth_edges_mark_both_sides_of_a_jump():
    d = np.full((4, 6), 1.0, np.float32)
    d[:, 3:] = 1.1
    e = depth_edges(d, 0.05)
    assert e[:, 2].all() and e[:, 3].all() and not e[:, [0, 1, 4, 5]].any()


def test_bad_options_and_input_are_refused():
    with pytest.raises(HoryonInputError, match="min_height_m"):
        DepthProposalOptions(min_height_m=0.2, max_height_m=0.1)
    with pytest.raises(HoryonInputError, match=r"\(H, W\)"):
        depth_proposals(np.zeros((4, 4, 1), np.float32), K)
