"""Anchor/query pair lists: drawn once with a fixed seed and saved, so every run scores the same pairs.

CSV header (exactly): ``pair_id,scene_a,im_a,inst_a,scene_q,im_q,inst_q,obj_id``; ``inst`` is the
index of the instance in that image's ``scene_gt`` list.

Protocol (the paper's): both views show the same object with at least ``min_visib`` of it visible;
anchor and query come from different scenes when the object appears in several scenes, else from
different images of its one scene (single-scene datasets such as lmo-s2, or Linemod's one scene
per object). Objects are drawn uniformly, then an anchor instance, then a query instance; no
ordered pair repeats.
"""

from __future__ import annotations

import csv
import io
from dataclasses import astuple, dataclass, fields
from pathlib import Path

import numpy as np

from horyon.data.base import PoseDataset
from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text


@dataclass(frozen=True)
class Pair:
    """One anchor (``*_a``) / query (``*_q``) pair of instances of object ``obj_id``."""

    pair_id: int
    scene_a: int
    im_a: int
    inst_a: int
    scene_q: int
    im_q: int
    inst_q: int
    obj_id: int

    @property
    def view_a(self) -> tuple[int, int, int]:
        """(scene, image, instance) of the anchor."""
        return (self.scene_a, self.im_a, self.inst_a)

    @property
    def view_q(self) -> tuple[int, int, int]:
        """(scene, image, instance) of the query."""
        return (self.scene_q, self.im_q, self.inst_q)


PAIR_HEADER = tuple(f.name for f in fields(Pair))


def eligible_instances(dataset: PoseDataset, min_visib: float = 0.5) -> dict[int, np.ndarray]:
    """obj_id → (N, 3) int64 rows ``(scene, im, inst)`` with visible fraction ≥ ``min_visib``, sorted.

    The visible fraction is ``visib_fract`` (scene_gt_info.json) or, where absent, the pixel ratio
    of ``mask_visib`` to ``mask``.
    """
    rows: dict[int, list[tuple[int, int, int]]] = {}
    for scene in dataset.scene_ids():
        for im in dataset.image_ids(scene):
            for inst in dataset.instances(scene, im):
                if visible_fraction(dataset, inst) >= min_visib:
                    rows.setdefault(inst.obj_id, []).append((scene, im, inst.inst))
    return {obj: np.asarray(sorted(r), dtype=np.int64).reshape(-1, 3) for obj, r in sorted(rows.items())}


def visible_fraction(dataset: PoseDataset, inst) -> float:
    """``visib_fract`` of the instance, or |mask_visib| / |mask| where the dataset has none."""
    if inst.visib_fract is not None:
        return inst.visib_fract
    if hasattr(dataset, "visible_fraction"):
        return dataset.visible_fraction(inst.scene_id, inst.im_id, inst.inst)
    full = int(dataset.mask(inst.scene_id, inst.im_id, inst.inst, visible=False).sum())
    return float(dataset.mask(inst.scene_id, inst.im_id, inst.inst, visible=True).sum()) / full if full else 0.0


def _query_candidates(rows: np.ndarray, a: int, cross_scene: bool) -> np.ndarray:
    """Indices of rows that may be the query for anchor row ``a``."""
    if cross_scene:
        return np.flatnonzero(rows[:, 0] != rows[a, 0])
    return np.flatnonzero((rows[:, 0] != rows[a, 0]) | (rows[:, 1] != rows[a, 1]))


def _pair_capacity(rows: np.ndarray, cross_scene: bool) -> int:
    """Number of distinct ordered (anchor, query) pairs the rule allows for one object."""
    key = rows[:, 0] if cross_scene else rows[:, 0] * (int(rows[:, 1].max()) + 1) + rows[:, 1]
    _, counts = np.unique(key, return_counts=True)
    return int((counts * (len(rows) - counts)).sum())


def make_pairs(dataset: PoseDataset, n: int, seed: int = 0, min_visib: float = 0.5) -> list[Pair]:
    """Draw ``n`` distinct pairs (deterministic for ``seed``); see the module docstring for the protocol."""
    if n <= 0:
        raise HoryonInputError(f"--n must be a positive number of pairs, got {n}")
    if not 0.0 <= min_visib <= 1.0:
        raise HoryonInputError(f"--min-visib must be in [0, 1], got {min_visib}")
    by_obj = eligible_instances(dataset, min_visib)
    cross = {obj: len(np.unique(r[:, 0])) > 1 for obj, r in by_obj.items()}
    capacity = {obj: _pair_capacity(r, cross[obj]) for obj, r in by_obj.items() if len(r) > 1}
    capacity = {obj: c for obj, c in capacity.items() if c > 0}
    if sum(capacity.values()) < n:
        raise HoryonInputError(
            f"{dataset.root}: only {sum(capacity.values())} distinct pairs have both views at least "
            f"{min_visib:.2f} visible; asked for --n {n} (lower --n or --min-visib)"
        )
    rng = np.random.default_rng(seed)
    pool = sorted(capacity)
    used: dict[int, set[tuple[int, int]]] = {obj: set() for obj in pool}
    pairs: list[Pair] = []
    while len(pairs) < n:
        obj = pool[int(rng.integers(len(pool)))]
        rows = by_obj[obj]
        a = int(rng.integers(len(rows)))
        cand = _query_candidates(rows, a, cross[obj])
        if cand.size == 0:
            continue
        q = int(cand[int(rng.integers(cand.size))])
        if (a, q) in used[obj]:
            continue
        used[obj].add((a, q))
        if len(used[obj]) == capacity[obj]:
            pool.remove(obj)
        (sa, ia, ka), (sq, iq, kq) = rows[a].tolist(), rows[q].tolist()
        pairs.append(Pair(len(pairs), sa, ia, ka, sq, iq, kq, obj))
    return pairs


def pairs_to_csv(pairs: list[Pair]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PAIR_HEADER)
    writer.writerows(astuple(p) for p in pairs)
    return buf.getvalue()


def write_pairs(path: str | Path, pairs: list[Pair], overwrite: bool = False) -> None:
    """Write a pair list atomically; refuse to replace an existing file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise HoryonInputError(f"{path} exists; pass --overwrite to replace it")
    atomic_write_text(path, pairs_to_csv(pairs))


def read_pairs(path: str | Path) -> list[Pair]:
    """Read and validate a pair list written by :func:`write_pairs` (or by hand, same header)."""
    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"pairs file not found: {path} (make one with `horyon pairs`)")
    with path.open(newline="", encoding="utf-8-sig") as fh:  # -sig: a spreadsheet's byte-order mark is not a column
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != PAIR_HEADER:
            raise HoryonInputError(f"{path}: header must be exactly {','.join(PAIR_HEADER)}, got {header}")
        pairs, seen = [], set()
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                pair = Pair(*(int(v) for v in row))
            except (TypeError, ValueError):
                raise HoryonInputError(f"{path} line {line_no}: expected {len(PAIR_HEADER)} integers, got {row}") from None
            if pair.pair_id in seen:
                raise HoryonInputError(f"{path} line {line_no}: duplicate pair_id {pair.pair_id}")
            seen.add(pair.pair_id)
            pairs.append(pair)
    if not pairs:
        raise HoryonInputError(f"{path}: no pairs after the header")
    return pairs
