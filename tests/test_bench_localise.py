import pytest

from horyon.localise.scoring import box_iou_xywh


def test_box_iou():
    assert box_iou_xywh((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert box_iou_xywh((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert box_iou_xywh((0, 0, 10, 10), (20, 20, 5, 5)) == 0.0
    assert box_iou_xywh((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0
