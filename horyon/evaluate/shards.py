"""Sharded evaluations: ``--shard i/n`` runs evaluate pairs i, i+n, …; :func:`merge_shards` combines
the finished shard folders into one run folder, rows in pair-list order."""

from __future__ import annotations

import csv
import io
import json
import warnings
from dataclasses import fields
from pathlib import Path

from horyon.core.environment import changed_keys
from horyon.data.pairs import Pair, read_pairs
from horyon.errors import HoryonInputError
from horyon.evaluate.options import parse_shard
from horyon.evaluate.records import PER_PAIR_HEADER, read_per_pair
from horyon.evaluate.run_folder import LOCATION_KEYS, finalise, identity, prepare_outdir, sha256_file
from horyon.io.images import atomic_write_text


def merge_shards(shard_dirs: list[Path], out: Path, overwrite: bool = False) -> dict:
    """Combine complete shard OUTDIRs (same config, shards 0..n-1 of one pair list) into ``out``."""
    from horyon.evaluate.run_lock import run_folder_lock

    with run_folder_lock(Path(out)):
        return _merge_shards(shard_dirs, Path(out), overwrite)


def _merge_shards(shard_dirs: list[Path], out: Path, overwrite: bool) -> dict:
    if not shard_dirs:
        raise HoryonInputError("--merge needs the shard OUTDIRs")
    configs, shards = [], {}
    for d in shard_dirs:
        d = Path(d)
        cfg_path, res_path = d / "config.json", d / "results.json"
        if not cfg_path.is_file() or not res_path.is_file():
            raise HoryonInputError(f"{d}: not a finished evaluation (needs config.json and results.json)")
        cfg = json.loads(cfg_path.read_text())
        res = json.loads(res_path.read_text())
        if not cfg.get("shard"):
            raise HoryonInputError(f"{d}: not a shard (it was run without --shard)")
        if not res.get("complete"):
            raise HoryonInputError(f"{d}: shard {cfg['shard']} is incomplete ({res['n_pairs']} of {res['n_pairs_selected']} pairs); rerun it")
        i, n = parse_shard(cfg["shard"])
        if i in shards:
            raise HoryonInputError(f"{d}: shard {cfg['shard']} given twice")
        shards[i] = (d, n)
        configs.append((d, cfg))
    ref_dir, ref = configs[0]
    # locations are stored relative to the shard's folder: make them absolute again
    ref = {k: (str((Path(ref_dir) / v).resolve()) if k in LOCATION_KEYS and isinstance(v, str) else v) for k, v in ref.items()}
    for d, cfg in configs[1:]:
        diff = changed_keys(identity(ref, ("shard",)), identity(cfg, ("shard",)))
        if diff:
            raise HoryonInputError(f"cannot merge {ref_dir} and {d}: configs differ in {', '.join(diff)}")
    n = {v[1] for v in shards.values()}
    if len(n) != 1 or sorted(shards) != list(range(next(iter(n)))):
        raise HoryonInputError(f"--merge needs shards 0..n-1 of one split, got {sorted(cfg['shard'] for _, cfg in configs)}")
    n = next(iter(n))
    position = _pair_positions(ref)
    rows: list[tuple[int, dict]] = []
    for i, (d, _) in sorted(shards.items()):
        for j, r in enumerate(read_per_pair(d / "per_pair.csv")):
            pos = position.get(int(r["pair_id"])) if position else j * n + i  # shards append in list order
            if pos is None:
                raise HoryonInputError(f"{d / 'per_pair.csv'}: pair {r['pair_id']} is not in {ref['pairs']}")
            rows.append((pos, r))
    rows.sort(key=lambda t: t[0])
    ids = [int(r["pair_id"]) for _, r in rows]
    if len(set(ids)) != len(ids) or len(rows) != ref["n_pairs_in_file"]:
        raise HoryonInputError(
            f"merged shards hold {len(set(ids))} distinct pairs ({len(ids)} rows) but the pair list has {ref['n_pairs_in_file']}"
        )
    config = dict(ref, shard=None)
    if any(cfg.get("environment") != ref.get("environment") for _, cfg in configs):
        # ``environment`` alone would claim the first shard's for all
        config["shard_environments"] = {cfg["shard"]: cfg.get("environment") for _, cfg in configs}
        warnings.warn(f"the shards of {out} ran under different library versions or thread counts: config.json records each shard's",
                      stacklevel=3)
    out = Path(out)
    prepare_outdir(out, config, overwrite)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PER_PAIR_HEADER)
    writer.writerows([r[c] for c in PER_PAIR_HEADER] for _, r in rows)
    atomic_write_text(out / "per_pair.csv", buf.getvalue())
    selection = [_pair_of(r) for _, r in rows]
    names = {o["obj_id"]: o["name"] for d, _ in shards.values() for o in json.loads((d / "results.json").read_text())["per_object"]}
    return finalise(out, config, selection, names)


def _pair_positions(config: dict) -> dict[int, int] | None:
    """pair_id → position in the pair list, when the config's pairs file is here (same content)."""
    path = Path(config["pairs"])
    if not path.is_file() or sha256_file(path) != config["pairs_sha256"]:
        return None
    return {p.pair_id: k for k, p in enumerate(read_pairs(path))}


def _pair_of(row: dict[str, str]) -> Pair:
    return Pair(*(int(row[f.name]) for f in fields(Pair)))
