"""benchmarks/pair_threshold_sweep.py: pair confidences, the sweep and the documented rule, and the report check."""

import numpy as np
import pytest


def rec(score, iou=0.0, returned=True):
    return {"score": score, "iou": iou, "returned": returned}


def test_pair_confidence_is_the_geometric_mean_and_a_missing_view_gives_zero(load_benchmark):
    m = load_benchmark("pair_threshold_sweep")
    conf, hit = m.pair_confidences([rec(0.64, 0.9), rec(0.25, 0.7), rec(0.9, 0.9), rec(0.9, 0.3),
                                    rec(0.8, 0.9), rec(0.0, 0.0, returned=False)])
    assert conf == pytest.approx([0.4, 0.9, 0.0]) and hit.tolist() == [True, False, False]
    with pytest.raises(ValueError):
        m.pair_confidences([rec(0.5)])


def test_sweep_and_rule(load_benchmark):
    m = load_benchmark("pair_threshold_sweep")
    standard = [rec(0.64, 0.9), rec(0.25, 0.7), rec(0.09, 0.8), rec(0.04, 0.8)]  # confidences 0.4 and 0.06, both right
    absent = [rec(s) for s in (0.01, 0.01, 0.04, 0.04, 0.09, 0.09, 0.36, 0.36)]  # 0.01, 0.04, 0.09, 0.36
    rows = m.sweep(standard, absent, [0.05, 0.1, 0.5], share=0.75)
    assert rows["t=0.05"] == {"both_found": 1.0, "absent_no_box": 0.5}
    assert rows["t=0.1"] == {"both_found": 0.5, "absent_no_box": 0.75}
    assert rows["rule"]["threshold"] == 0.1
    assert m.sweep(standard, absent, [0.05], share=0.75)["rule"]["threshold"] is None
    assert np.isclose(rows["t=0.5"]["absent_no_box"], 1.0) and rows["t=0.5"]["both_found"] == 0.0


def test_reports_not_made_with_every_pair_found_are_refused_by_name(load_benchmark):
    m = load_benchmark("pair_threshold_sweep")
    good = {"pairs": "p.csv", "given_anchor_box": False, "overrides": ["pair_min_confidence=1e-9"]}
    m.check_report(good, "a.json", 0.05)
    with pytest.raises(SystemExit, match="b.json: made without --set pair_min_confidence"):
        m.check_report({**good, "overrides": []}, "b.json", 0.05)
    with pytest.raises(SystemExit, match="c.json: not a report of both views"):
        m.check_report({**good, "pairs": None}, "c.json", 0.05)
    with pytest.raises(SystemExit, match="d.json: not a report of both views"):
        m.check_report({**good, "given_anchor_box": True}, "d.json", 0.05)
