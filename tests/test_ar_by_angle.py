"""benchmarks/ar_by_angle.py: the pair's relative rotation angle and AR per angle bin."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation


def test_relative_rotation_angle_is_geodesic_and_frame_independent(load_benchmark):
    m = load_benchmark("ar_by_angle")
    R_a = Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix()
    for deg in (0.0, 45.0, 179.0):
        turn = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert m.rotation_angle_deg(R_a, turn @ R_a) == pytest.approx(deg, abs=1e-6)


def test_ar_per_bin_counts_every_pair_once(load_benchmark):
    m = load_benchmark("ar_by_angle")
    ar = np.array([1.0, 0.5, 0.0, 0.2, 0.4])
    angle = np.array([10.0, 29.9, 30.0, 150.0, 180.0])  # 180° falls in the last bin
    cells = m.by_angle(ar, angle)
    assert [n for n, _ in cells] == [2, 1, 0, 0, 2]
    assert cells[0][1] == pytest.approx(0.75) and cells[4][1] == pytest.approx(0.3) and np.isnan(cells[2][1])


_PAIR_KEY = ("scene_a", "im_a", "inst_a", "scene_q", "im_q", "inst_q")


def _write_run(folder: Path, pairs: list[tuple[int, ...]]) -> Path:
    folder.mkdir()
    lines = [",".join(("pair_id", "ar") + _PAIR_KEY)]
    lines += [",".join(map(str, (i, 0.5) + p)) for i, p in enumerate(pairs)]
    (folder / "per_pair.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_runs_of_other_pairs_are_refused_by_name(tmp_path, load_benchmark):
    m = load_benchmark("ar_by_angle")
    a = _write_run(tmp_path / "a", [(2, 1, 0, 2, 5, 0), (2, 3, 1, 2, 7, 1)])
    b = _write_run(tmp_path / "b", [(2, 3, 1, 2, 7, 1), (2, 1, 0, 2, 5, 0)])  # same pairs, other order
    c = _write_run(tmp_path / "c", [(2, 1, 0, 2, 5, 0), (2, 3, 1, 2, 9, 1)])
    assert [len(rows) for rows in m.read_runs([a, b])] == [2, 2]
    with pytest.raises(SystemExit, match="c/per_pair.csv: its pairs are not those of"):
        m.read_runs([a, c])
