"""Camera files from users: wrong types, implausible cameras and BOP's depth_scale (issue 19, items 2, 3, 12)."""

from __future__ import annotations

import json

import pytest

from horyon.cli.estimate import depth_scale_mm
from horyon.errors import HoryonInputError
from horyon.core.frame import Intrinsics

GOOD = {"fx": 572.4, "fy": 573.6, "cx": 325.3, "cy": 242.0, "width": 640, "height": 480}


def write(tmp_path, data, name="camera.json", encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes((data if isinstance(data, str) else json.dumps(data)).encode(encoding))
    return path


def test_a_good_file_and_bop_cam_k(tmp_path):
    assert Intrinsics.from_json(write(tmp_path, GOOD)).fx == 572.4
    bop = {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 0.1}
    assert Intrinsics.from_json(write(tmp_path, bop), 640, 480).cy == 242.0


@pytest.mark.parametrize(
    "data, message",
    [
        ([572.4, 573.6, 325.3, 242.0], "expected a JSON object, got list"),
        ({**GOOD, "fx": "abc"}, "'fx' must be a number, got 'abc'"),
        ({**GOOD, "cy": None}, "'cy' must be a number, got None"),
        ({"cam_K": ["572", 0, 325, 0, 573, 242, 0, 0, 1], "width": 640, "height": 480}, "'cam_K' must be a number"),
        ({"cam_K": [1, 2, 3], "width": 640, "height": 480}, "'cam_K' must be a list of 9 numbers"),
        ({**GOOD, "width": "640"}, "'width' must be a number"),
        ({**GOOD, "fx": 3.6, "fy": 3.6}, "implausible .* focal length in mm"),
        ({**GOOD, "cx": 5000.0}, "principal point .* far outside"),
    ],
)
def test_wrong_types_and_implausible_cameras_are_clear_errors(tmp_path, data, message):
    with pytest.raises(HoryonInputError, match=message):
        Intrinsics.from_json(write(tmp_path, data))


def test_a_latin1_file_is_a_clear_error(tmp_path):
    path = write(tmp_path, '{"fx": 572.4, "note": "caméra"}', encoding="latin-1")
    with pytest.raises(HoryonInputError, match="not UTF-8"):
        Intrinsics.from_json(path)


def test_the_camera_files_depth_scale_is_used_and_a_disagreement_refused(tmp_path):
    bop = write(tmp_path, {**GOOD, "depth_scale": 0.1})
    plain = write(tmp_path, GOOD, "plain.json")
    assert depth_scale_mm(None, bop) == 0.1 and depth_scale_mm(0.1, bop) == 0.1
    assert depth_scale_mm(None, plain) == 1.0 and depth_scale_mm(2.0, plain) == 2.0
    with pytest.raises(HoryonInputError, match="disagrees with depth_scale 0.1"):
        depth_scale_mm(1.0, bop)
    with pytest.raises(HoryonInputError, match="depth_scale' must be > 0"):
        depth_scale_mm(None, write(tmp_path, {**GOOD, "depth_scale": 0}, "zero.json"))


def test_depth_in_the_wrong_unit_is_refused_with_the_scale_that_fits():
    """Issue 19, item 1 (the plausibility half): centimetres or metres read as millimetres."""
    import numpy as np

    from horyon.cli.estimate import check_depth_range

    check_depth_range(np.full((4, 4), 0.6, np.float32), "d", 1.0)
    check_depth_range(np.zeros((4, 4), np.float32), "d", 1.0)  # no depth: reported later, per view
    with pytest.raises(HoryonInputError, match=r"median depth 0.06 m .*--depth-scale 10 would make it 0.60 m"):
        check_depth_range(np.full((4, 4), 0.06, np.float32), "--anchor-depth cm.png", 1.0)  # cm read as mm
    with pytest.raises(HoryonInputError, match=r"--depth-scale 1000 would make it 0.60 m"):
        check_depth_range(np.full((4, 4), 0.0006, np.float32), "d", 1.0)  # float metres read as mm
    with pytest.raises(HoryonInputError, match="outside what RGB-D sensors measure"):
        check_depth_range(np.full((4, 4), 60.0, np.float32), "d", 1.0)


def test_a_pose_on_a_handful_of_inliers_is_flagged_low_confidence():
    """Issue 19, item 3: 7 inliers of 7,846 is reported as low confidence (the result JSON says so too)."""
    import numpy as np

    from horyon.core.contracts import LOW_CONFIDENCE_INLIERS, PoseEstimate

    assert PoseEstimate(np.eye(4), True, n_matches=7846, n_inliers=7).low_confidence
    assert not PoseEstimate(np.eye(4), True, n_matches=6022, n_inliers=121).low_confidence  # the demo: 2 %, fine
    assert not PoseEstimate.failure("no pose", n_inliers=3).low_confidence and LOW_CONFIDENCE_INLIERS == 15
