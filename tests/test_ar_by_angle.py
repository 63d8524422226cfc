"""benchmarks/ar_by_angle.py: the pair's relative rotation angle and AR per angle bin."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("ar_by_angle", ROOT / "benchmarks" / "ar_by_angle.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["ar_by_angle"] = module
    spec.loader.exec_module(module)
    return module


def test_relative_rotation_angle_is_geodesic_and_frame_independent():
    m = _module()
    R_a = Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix()
    for deg in (0.0, 45.0, 179.0):
        turn = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert m.rotation_angle_deg(R_a, turn @ R_a) == pytest.approx(deg, abs=1e-6)


def test_ar_per_bin_counts_every_pair_once():
    m = _module()
    ar = np.array([1.0, 0.5, 0.0, 0.2, 0.4])
    angle = np.array([10.0, 29.9, 30.0, 150.0, 180.0])  # 180° falls in the last bin
    cells = m.by_angle(ar, angle)
    assert [n for n, _ in cells] == [2, 1, 0, 0, 2]
    assert cells[0][1] == pytest.approx(0.75) and cells[4][1] == pytest.approx(0.3) and np.isnan(cells[2][1])
