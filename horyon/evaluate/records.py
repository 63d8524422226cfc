"""``per_pair.csv``: one :class:`PairRow` per evaluated pair; the dataclass's fields define the header.

A field with ``columns`` metadata spreads a tuple over several columns (the pose, VSD per τ). Floats
are written as their shortest round-trip text, so a resumed run re-reads identical values.
"""

from __future__ import annotations

import csv
import io
import json
import typing
from dataclasses import dataclass, field, fields
from typing import Any
from pathlib import Path

import numpy as np

from horyon.errors import HoryonInputError
from horyon.evaluate.predictions import POSE_COLUMNS, fnum
from horyon.evaluate.report import PairRecord

VSD_TAU_COLUMNS = tuple(f"e_vsd_tau{k:02d}" for k in range(5, 51, 5))


def _maybe_float(x) -> float | None:
    return None if x is None else float(x)


def _spread(columns: tuple[str, ...]) -> dict:
    return {"columns": columns}


@dataclass
class PairRow:
    """One evaluated pair. ``pose`` is T_A→Q (r11…r33, t in mm), empty for a failure."""

    pair_id: int
    obj_id: int
    scene_a: int
    im_a: int
    inst_a: int
    scene_q: int
    im_q: int
    inst_q: int
    failed: bool
    reason: str
    seconds: float
    pose: tuple[float, ...] | None = field(metadata=_spread(POSE_COLUMNS))
    e_vsd: tuple[float, ...] = field(metadata=_spread(VSD_TAU_COLUMNS))
    e_mssd: float
    e_mspd: float
    e_add: float
    add_type: str
    vsd_recall: float
    mssd_recall: float
    mspd_recall: float
    ar: float
    add_correct: bool
    iou_a: float | None
    iou_q: float | None
    n_matches: int | None
    n_inliers: int | None
    shortcuts: dict

    @classmethod
    def from_scores(cls, pair, T_a2q_mm: np.ndarray | None, reason: str, seconds: float, scores, ious, estimate) -> "PairRow":
        """The row of ``pair`` (a :class:`~horyon.data.pairs.Pair`) from its pose (None = failed) and scores."""
        pose = None if T_a2q_mm is None else tuple(float(v) for v in (*T_a2q_mm[:3, :3].reshape(-1), *T_a2q_mm[:3, 3]))
        return cls(
            pair.pair_id, pair.obj_id, pair.scene_a, pair.im_a, pair.inst_a, pair.scene_q, pair.im_q, pair.inst_q,
            failed=T_a2q_mm is None, reason=" ".join(reason.split())[:300], seconds=seconds, pose=pose,
            e_vsd=tuple(float(v) for v in scores.e_vsd), e_mssd=float(scores.e_mssd), e_mspd=float(scores.e_mspd),
            e_add=float(scores.e_add), add_type=scores.add_type, vsd_recall=float(scores.vsd_recall),
            mssd_recall=float(scores.mssd_recall), mspd_recall=float(scores.mspd_recall), ar=float(scores.ar),
            add_correct=bool(scores.add_correct), iou_a=_maybe_float(ious[0]), iou_q=_maybe_float(ious[1]),
            n_matches=None if estimate is None else getattr(estimate, "n_matches", None),
            n_inliers=None if estimate is None else getattr(estimate, "n_inliers", None),
            shortcuts=scores.shortcuts,
        )

    def to_csv(self) -> list[str]:
        out: list[str] = []
        for f in fields(self):
            value = getattr(self, f.name)
            if "columns" in f.metadata:
                out += [fnum(v) for v in value] if value is not None else [""] * len(f.metadata["columns"])
            elif isinstance(value, bool):
                out.append("1" if value else "0")
            elif f.name == "seconds":
                out.append(f"{value:.4f}")
            elif isinstance(value, float):
                out.append(fnum(value))
            elif value is None:
                out.append("")
            elif isinstance(value, dict):
                out.append(json.dumps(value, sort_keys=True))
            else:
                out.append(str(value))
        return out

    @classmethod
    def from_csv(cls, row: dict[str, str]) -> "PairRow":
        """The inverse of :meth:`to_csv`, from a row read with :func:`read_per_pair` (column → text)."""
        hints = typing.get_type_hints(cls)
        values: dict[str, Any] = {}
        for f in fields(cls):
            kind = hints[f.name]
            if "columns" in f.metadata:
                texts = [row[c] for c in f.metadata["columns"]]
                values[f.name] = None if all(t == "" for t in texts) else tuple(float(t) for t in texts)
            elif kind is bool:
                values[f.name] = row[f.name] == "1"
            elif kind is dict:
                values[f.name] = json.loads(row[f.name])
            elif kind is str:
                values[f.name] = row[f.name]
            else:  # int, float, or one of them | None
                number = int if int in (kind, *typing.get_args(kind)) else float
                values[f.name] = None if row[f.name] == "" else number(row[f.name])
        return cls(**values)

    def to_record(self) -> PairRecord:
        """The summary's view of the row (its scores as :class:`~horyon.evaluate.scoring.PairScores`)."""
        from horyon.evaluate.scoring import PairScores

        scores = PairScores(
            e_vsd=np.array(self.e_vsd, dtype=np.float64), e_mssd=self.e_mssd, e_mspd=self.e_mspd, e_add=self.e_add,
            add_type=self.add_type, vsd_recall=self.vsd_recall, mssd_recall=self.mssd_recall,
            mspd_recall=self.mspd_recall, ar=self.ar, add_correct=self.add_correct, shortcuts=self.shortcuts,
            is_failed=self.failed,
        )
        return PairRecord(self.pair_id, self.obj_id, self.failed, self.reason, scores, self.iou_a, self.iou_q)


PER_PAIR_HEADER: tuple[str, ...] = tuple(
    c for f in fields(PairRow) for c in (f.metadata["columns"] if "columns" in f.metadata else (f.name,))
)


def row_to_record(row: dict[str, str]) -> PairRecord:
    """A per_pair.csv row (column → text) as the summary's :class:`PairRecord`."""
    return PairRow.from_csv(row).to_record()


def read_per_pair(path: Path, repair: bool = False) -> list[dict[str, str]]:
    """Rows of a per_pair.csv. A last line cut short by a kill is dropped (and cut from the file if ``repair``)."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
        if repair:
            with path.open("r+b") as fh:
                fh.truncate(len(data))
    reader = csv.reader(io.StringIO(data.decode("utf-8")))
    header = next(reader, None)
    if header is None:
        return []
    if tuple(header) != PER_PAIR_HEADER:
        raise HoryonInputError(f"{path}: not a per_pair.csv of this version of horyon (unexpected header)")
    rows = []
    for line_no, r in enumerate(reader, start=2):
        if len(r) != len(header) or tuple(r) == PER_PAIR_HEADER:  # a repeated header (files joined by hand)
            continue
        if not r[0].strip().isdigit():
            raise HoryonInputError(f"{path} line {line_no}: pair_id {r[0]!r} is not an integer")
        rows.append(dict(zip(header, r)))
    return rows
