"""The inlier threshold relative to the object's size (issue 19, item 1): depth in the wrong unit
does not make every match an inlier."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from horyon.core.contracts import ViewHint
from horyon.errors import HoryonInputError
from horyon.geometry.crop import box_from_mask
from horyon.geometry.pose import rotation_error_deg
from horyon.pipeline import PoseEstimator, pipeline_config
from horyon.pipeline.lift import object_extent_m

DEMO = Path(__file__).resolve().parents[1] / "horyon" / "assets" / "demo"


@pytest.fixture(scope="module")
def demo_pair():
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import read_pairs

    ds = BopDataset(DEMO, split="train", models="models")
    p = read_pairs(DEMO / "pairs.csv")[0]
    frames = ds.frame(p.scene_a, p.im_a), ds.frame(p.scene_q, p.im_q)
    masks = ds.mask(p.scene_a, p.im_a, p.inst_a), ds.mask(p.scene_q, p.im_q, p.inst_q)
    hints = [ViewHint(tuple(float(v) for v in box_from_mask(m)), m) for m in masks]
    return frames, hints


def _scaled(frame, factor: float):
    return replace(frame, depth_m=(frame.depth_m * factor).astype(np.float32))


def test_object_extent_ignores_stray_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.1, size=(1000, 3))
    assert object_extent_m(pts) == pytest.approx(0.9 * 0.1 * np.sqrt(3), rel=0.05)
    assert object_extent_m(np.vstack([pts, [[5.0, 5.0, 5.0]] * 10])) == pytest.approx(object_extent_m(pts), rel=0.05)
    assert object_extent_m(pts[:1]) == 0.0


def test_a_scene_in_centimetres_is_not_all_inliers_with_a_relative_threshold(demo_pair):
    (fa, fq), (ha, hq) = demo_pair
    absolute = PoseEstimator(pipeline_config("xfeat", "oracle", "oracle", ["registration.threshold_cap_fraction=null"]))
    # the registration alone: the ICP's voxel grid is in metres, so which hypothesis it prefers is not scale-free
    relative = PoseEstimator(pipeline_config("xfeat", "oracle", "oracle", ["registration.threshold_fraction=0.068", "refine.method=none"]))
    right = relative.estimate(fa, fq, "object", ha, hq)
    assert right.success and 0.003 < right.inlier_threshold_m < 0.03
    # the same files with depth read 10x too small (centimetres taken for millimetres)
    wrong_abs = absolute.estimate(_scaled(fa, 0.1), _scaled(fq, 0.1), "object", ha, hq)
    wrong_rel = relative.estimate(_scaled(fa, 0.1), _scaled(fq, 0.1), "object", ha, hq)
    # the absolute 10 mm: nearly everything agrees (demo pair: 105 of 120, against 49 at the right scale)
    assert wrong_abs.n_inliers > 0.8 * wrong_abs.n_matches and wrong_abs.n_inliers > 1.8 * right.n_inliers
    assert wrong_rel.inlier_threshold_m == pytest.approx(right.inlier_threshold_m / 10, rel=1e-6)
    assert wrong_rel.n_inliers < 0.9 * wrong_rel.n_matches
    assert abs(wrong_rel.n_inliers - right.n_inliers) <= 0.1 * right.n_inliers + 2  # scale-free: the same verdicts
    assert rotation_error_deg(wrong_rel.T_a2q_m, right.T_a2q_m) < 1.0


def test_the_default_cap_keeps_a_wrongly_scaled_scene_from_being_all_inliers(demo_pair):
    (fa, fq), (ha, hq) = demo_pair
    default = PoseEstimator(pipeline_config("xfeat", "oracle", "oracle"))
    uncapped = PoseEstimator(pipeline_config("xfeat", "oracle", "oracle", ["registration.threshold_cap_fraction=null"]))
    right = default.estimate(fa, fq, "object", ha, hq)
    assert right.inlier_threshold_m == pytest.approx(0.01)  # a 10+ cm object: the absolute 10 mm holds
    small = [_scaled(fa, 0.1), _scaled(fq, 0.1)]
    capped, loose = default.estimate(*small, "object", ha, hq), uncapped.estimate(*small, "object", ha, hq)
    assert loose.n_inliers > 0.8 * loose.n_matches
    assert capped.inlier_threshold_m < 0.003 and capped.n_inliers < 0.6 * capped.n_matches


def test_the_fraction_must_be_a_fraction():
    with pytest.raises(HoryonInputError, match="threshold_fraction"):
        pipeline_config("xfeat", overrides=["registration.threshold_fraction=2"])
