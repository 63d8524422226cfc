"""``horyon benchmark``: the paper's Table II in one command, for any method we have.

For each requested dataset found under ``--root``: make (or reuse) the seeded cross-scene pair
list ``OUTDIR/<name>/pairs.csv``, write the prompts used to ``OUTDIR/<name>/prompts.json``, run
the resumable evaluation into ``OUTDIR/<name>/eval`` (or ``eval-shard-i-of-n``), and collect
AR / ADD / mIoU per dataset and their average into ``OUTDIR/benchmark.json`` and ``.md``.
Missing dataset folders are reported and skipped; a folder in the wrong layout is reported with
what was expected where, and the run goes on with the other datasets.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from horyon.data.base import PoseDataset
from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text
from horyon.suites import PAPER_DATASETS, SuiteDataset, get_suite, load_suite_prompts


@dataclass
class BenchmarkOptions:
    root: Path
    out: Path
    method: str
    datasets: tuple[str, ...] = PAPER_DATASETS
    crop: str = "oracle"
    mask: str = "oracle"
    prompt_type: str = "standard"
    prompts: Path | None = None  # a prompts.json (one dataset) or a folder of <name>.json files
    pairs_per_dataset: int = 2000
    seed: int = 0
    min_visib: float = 0.5
    overrides: list[str] = field(default_factory=list)  # pipeline keys, as --set key=value
    device: str = "cpu"
    shard: tuple[int, int] | None = None
    limit: int | None = None
    overwrite: bool = False
    progress: bool = True


@dataclass
class DatasetOutcome:
    name: str
    status: str  # "done", "missing", "error", "partial"
    message: str = ""
    results: dict | None = None
    paths: dict = field(default_factory=dict)


def prompts_for_dataset(suite: SuiteDataset, dataset: PoseDataset, override: Path | None) -> dict | None:
    """The prompt table (obj_id → variants, strings only) a benchmark run gives the method.

    ``--prompts`` (a file, or ``<folder>/<name>.json``) when given; else the dataset folder's own
    ``prompts.json`` merged over the prompts shipped for the suite (the dataset's entries win, per
    object and per prompt type; the shipped table fills what it lacks); None when there are none
    (methods that need prompts then fail with a message naming the missing file).
    """
    raw: dict | None = None
    if override is not None:
        path = override / f"{suite.name}.json" if override.is_dir() else override
        if not path.is_file():
            raise HoryonInputError(f"--prompts: {path} not found")
        raw = json.loads(path.read_text())
    elif suite.kind == "real275":
        raw = {str(k): v for k, v in dataset.prompts().items()}
    else:
        shipped: dict = {}
        try:
            shipped = load_suite_prompts(suite.name)
        except HoryonInputError:
            pass
        try:
            own = {str(k): v for k, v in dataset.prompts().items()}
        except HoryonInputError:
            own = {}
        if not shipped and not own:
            return None
        raw = {k: {**shipped.get(k, {}), **own.get(k, {})} for k in sorted({*shipped, *own}, key=int)}
    return {str(k): {f: v for f, v in entry.items() if isinstance(v, str)} for k, entry in raw.items()}


def _open(suite: SuiteDataset, root: Path) -> tuple[PoseDataset | None, DatasetOutcome | None]:
    folder = suite.find(root)
    if folder is None:
        tried = ", ".join(str(root / f) for f in suite.folders)
        return None, DatasetOutcome(suite.name, "missing", f"not found (looked for {tried})")
    try:
        return suite.open(folder), None
    except HoryonInputError as exc:
        return None, DatasetOutcome(suite.name, "error", str(exc))


def run_benchmark(opts: BenchmarkOptions) -> dict:
    """Run every requested dataset; returns the ``benchmark.json`` dictionary."""
    from horyon.data.pairs import make_pairs, read_pairs, write_pairs
    from horyon.evaluate.runner import EvalOptions, run_evaluation

    out = Path(opts.out)
    outcomes: list[DatasetOutcome] = []
    for name in opts.datasets:
        suite = get_suite(name)
        dataset, failure = _open(suite, Path(opts.root))
        if failure is not None:
            print(f"[{name}] {failure.status}: {failure.message}")
            outcomes.append(failure)
            continue
        ddir = out / name
        ddir.mkdir(parents=True, exist_ok=True)
        try:
            pairs_path = ddir / "pairs.csv"
            if pairs_path.is_file():
                print(f"[{name}] reusing {pairs_path} ({len(read_pairs(pairs_path))} pairs)")
            else:
                pairs = make_pairs(dataset, opts.pairs_per_dataset, seed=opts.seed, min_visib=opts.min_visib)
                write_pairs(pairs_path, pairs)
                print(f"[{name}] wrote {len(pairs)} pairs to {pairs_path}")
            prompts_path: Path | None = ddir / "prompts.json"
            table = prompts_for_dataset(suite, dataset, opts.prompts)
            if table is None:
                print(f"[{name}] no prompts ({get_suite(name).prompts_source}); only prompt-free methods can run")
                prompts_path = None
            else:
                text = json.dumps(table, indent=1, sort_keys=True) + "\n"
                if not prompts_path.is_file() or prompts_path.read_text() != text:
                    atomic_write_text(prompts_path, text)
            sub = "eval" if opts.shard is None else f"eval-shard-{opts.shard[0]}-of-{opts.shard[1]}"
            eval_opts = EvalOptions(
                dataset=Path(dataset.root), pairs=pairs_path, out=ddir / sub, method=opts.method,
                split=suite.split, crop=opts.crop, mask=opts.mask, prompt_type=opts.prompt_type,
                prompts=prompts_path, overrides=list(opts.overrides), device=opts.device, shard=opts.shard,
                limit=opts.limit, overwrite=opts.overwrite, progress=opts.progress,
            )
            results = run_evaluation(eval_opts, dataset=dataset)
        except HoryonInputError as exc:
            print(f"[{name}] error: {exc}")
            outcomes.append(DatasetOutcome(name, "error", str(exc)))
            continue
        status = "done" if results.get("complete", True) and opts.shard is None else "partial"
        outcomes.append(DatasetOutcome(name, status, results=results, paths={"pairs": str(pairs_path), "eval": str(ddir / sub)}))
    table = benchmark_table(outcomes, opts)
    atomic_write_text(out / "benchmark.json", json.dumps(table, indent=2) + "\n")
    atomic_write_text(out / "benchmark.md", benchmark_markdown(table))
    return table


def benchmark_table(outcomes: list[DatasetOutcome], opts: BenchmarkOptions) -> dict:
    """Per-dataset AR / ADD / mIoU and their average over the datasets that were evaluated."""
    rows = []
    for o in outcomes:
        row = {"dataset": o.name, "title": get_suite(o.name).title, "status": o.status, "message": o.message, **o.paths}
        if o.results is not None:
            row.update({k: o.results.get(k) for k in ("AR", "ADD", "mIoU", "AR_VSD", "AR_MSSD", "AR_MSPD", "n_pairs", "n_failed")})
        rows.append(row)
    done = [r for r in rows if r["status"] in ("done", "partial")]
    average = None
    if done:
        average = {}
        for key in ("AR", "ADD", "mIoU"):
            vals = [r[key] for r in done if r.get(key) is not None]
            average[key] = sum(vals) / len(vals) if len(vals) == len(done) else None
    config = {
        "method": opts.method, "crop": opts.crop, "mask": opts.mask, "prompt_type": opts.prompt_type,
        "pairs_per_dataset": opts.pairs_per_dataset, "seed": opts.seed, "min_visib": opts.min_visib,
        "overrides": list(opts.overrides),
        "shard": None if opts.shard is None else f"{opts.shard[0]}/{opts.shard[1]}", "limit": opts.limit,
    }
    return {"config": config, "datasets": rows, "average": average}


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def benchmark_markdown(table: dict) -> str:
    """The paper's Table II layout: AR / ADD / mIoU per dataset, then the average."""
    rows = [r for r in table["datasets"] if r["status"] in ("done", "partial")]
    cfg = table["config"]
    head = f"Method `{cfg['method']}`, crop `{cfg['crop']}`, mask `{cfg['mask']}`, prompts `{cfg['prompt_type']}`"
    lines = [head, ""]
    if rows:
        cols = [r["title"] for r in rows] + ["Average"]
        lines.append("| | " + " | ".join(f"{c} AR | {c} ADD | {c} mIoU" for c in cols) + " |")
        lines.append("|---" * (1 + 3 * len(cols)) + "|")
        cells = []
        for r in rows:
            cells += [_fmt(r.get("AR")), _fmt(r.get("ADD")), _fmt(r.get("mIoU"))]
        avg = table["average"] or {}
        cells += [_fmt(avg.get("AR")), _fmt(avg.get("ADD")), _fmt(avg.get("mIoU"))]
        lines.append(f"| {cfg['method']} | " + " | ".join(cells) + " |")
        partial = [r["title"] for r in rows if r["status"] == "partial"]
        if partial:
            lines += ["", f"Partial (shard or --limit): {', '.join(partial)}."]
    skipped = [r for r in table["datasets"] if r["status"] in ("missing", "error")]
    if skipped:
        lines += ["", "Not evaluated:"] + [f"- {r['title']} ({r['dataset']}): {r['status']} — {r['message']}" for r in skipped]
    return "\n".join(lines) + "\n"


def merge_benchmark(opts: BenchmarkOptions) -> dict:
    """Merge each dataset's finished ``eval-shard-i-of-n`` folders into ``eval`` and rebuild the table."""
    from horyon.evaluate.runner import merge_shards

    out = Path(opts.out)
    outcomes = []
    for name in opts.datasets:
        ddir = out / name
        shard_dirs = sorted(ddir.glob("eval-shard-*-of-*"))
        if not shard_dirs:
            outcomes.append(DatasetOutcome(name, "missing", f"no shard folders in {ddir}"))
            continue
        try:
            results = merge_shards(shard_dirs, ddir / "eval", overwrite=opts.overwrite)
        except HoryonInputError as exc:
            outcomes.append(DatasetOutcome(name, "error", str(exc)))
            continue
        outcomes.append(DatasetOutcome(name, "done", results=results, paths={"pairs": str(ddir / "pairs.csv"), "eval": str(ddir / "eval")}))
    table = benchmark_table(outcomes, opts)
    atomic_write_text(out / "benchmark.json", json.dumps(table, indent=2) + "\n")
    atomic_write_text(out / "benchmark.md", benchmark_markdown(table))
    return table
