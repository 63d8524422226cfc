"""``predictions.csv``: T_A→Q poses (mm) made elsewhere, one row per pair, read with checks."""

from __future__ import annotations

import csv
import io
import warnings
from pathlib import Path

import numpy as np

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text

PRED_HEADER = ("pair_id", "r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32", "r33", "tx_mm", "ty_mm", "tz_mm")
POSE_COLUMNS = PRED_HEADER[1:]


def fnum(x: float) -> str:
    """Exact text of a float (shortest round-trip repr), so resumed runs re-read identical values."""
    return repr(float(x))


def check_rotation(R: np.ndarray, where: str, tol: float = 0.02) -> None:
    """Refuse a matrix that is not a rotation: |RRᵀ − I| > ``tol`` (stored LM-O rotations reach 0.01),
    or a mirror (det < 0)."""
    if not np.all(np.isfinite(R)):
        raise HoryonInputError(f"{where}: the pose holds non-finite values")
    dev = float(np.abs(R @ R.T - np.eye(3)).max())
    if dev > tol or np.linalg.det(R) <= 0:
        raise HoryonInputError(
            f"{where}: r11…r33 is not a rotation (|R Rᵀ − I| = {dev:.3g}, det = {np.linalg.det(R):.3g}; "
            f"expected an orthonormal matrix with det +1)"
        )


def read_predictions(path: str | Path) -> dict[int, np.ndarray]:
    """predictions.csv (header exactly ``pair_id,r11,…,r33,tx_mm,ty_mm,tz_mm``) → pair_id → T_A→Q 4×4 (mm).

    Every rotation must be one (:func:`check_rotation`); translations that all stay below 10 mm
    draw a warning, since they look like metres.
    """
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"predictions file not found: {path}")
    out: dict[int, np.ndarray] = {}
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != PRED_HEADER:
            raise HoryonInputError(f"{path}: header must be exactly {','.join(PRED_HEADER)}, got {header}")
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(PRED_HEADER):
                raise HoryonInputError(f"{path} line {line_no}: expected {len(PRED_HEADER)} values, got {len(row)}")
            try:
                pair_id = int(row[0])
                vals = np.array([float(v) for v in row[1:]], dtype=np.float64)
            except ValueError:
                raise HoryonInputError(f"{path} line {line_no}: pair_id must be an integer and the rest numbers") from None
            if pair_id in out:
                raise HoryonInputError(f"{path} line {line_no}: duplicate pair_id {pair_id}")
            T = np.eye(4, dtype=np.float64)
            T[:3, :3] = vals[:9].reshape(3, 3)
            T[:3, 3] = vals[9:]
            check_rotation(T[:3, :3], f"{path} line {line_no} (pair {pair_id})")
            if not np.all(np.isfinite(T[:3, 3])):
                raise HoryonInputError(f"{path} line {line_no} (pair {pair_id}): the translation holds non-finite values")
            out[pair_id] = T
    if out and max(float(np.linalg.norm(T[:3, 3])) for T in out.values()) < 10.0:
        warnings.warn(
            f"{path}: every translation is below 10 mm; tx_mm, ty_mm, tz_mm must be millimetres (metres × 1000?)",
            stacklevel=2,
        )
    return out


def predictions_to_csv(poses_a2q_mm: dict[int, np.ndarray]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PRED_HEADER)
    for pair_id in sorted(poses_a2q_mm):
        T = np.asarray(poses_a2q_mm[pair_id], dtype=np.float64)
        writer.writerow([pair_id, *(fnum(v) for v in T[:3, :3].reshape(-1)), *(fnum(v) for v in T[:3, 3])])
    return buf.getvalue()


def write_predictions(path: str | Path, poses_a2q_mm: dict[int, np.ndarray], overwrite: bool = False) -> None:
    """Write T_A→Q poses (mm) as predictions.csv, atomically; refuse to replace a file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise HoryonInputError(f"{path} exists; pass overwrite to replace it")
    atomic_write_text(path, predictions_to_csv(poses_a2q_mm))
