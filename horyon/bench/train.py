"""``horyon bench train``: training throughput (pairs/s) with and without the encoder cache, and
``--overfit``: the overfitting check (a few pairs, a few hundred steps, validation on the same pairs).

Both go through the real recipe code (:func:`horyon.train.run.train`, Lightning included) on a BOP
dataset (``--dataset``, split ``test``). Throughput counts every step's wall time,
data loading included, after ``--warmup`` steps; the one-off cache build is reported apart. The process
CPU time per step is printed too: on a shared machine it is the better measure of the cost
(with ``--threads 1`` it equals the wall time on an idle core).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

NAME = "train"
HELP = "training throughput (pairs/s) with/without encoder caching; --overfit runs the overfitting check"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True, help="BOP dataset root (e.g. lmo-s2)")
    p.add_argument("--split", default="test")
    p.add_argument("--crop", type=int, default=192, help="crop size S (features at S/2)")
    p.add_argument("--batch-size", type=int, default=4, help="pairs per step")
    p.add_argument("--steps", type=int, default=6, help="timed steps per mode (throughput)")
    p.add_argument("--warmup", type=int, default=2, help="untimed first steps per mode (at least 1)")
    p.add_argument("--pairs", type=int, default=8, help="pairs drawn from the dataset (throughput)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: on a shared CPU more threads were slower; 0 = torch's default)")
    p.add_argument("--overfit", action="store_true", help="run the overfitting check instead")
    p.add_argument("--overfit-pairs", type=int, default=4)
    p.add_argument("--overfit-steps", type=int, default=300)
    p.add_argument("--val-every", type=int, default=25, help="validation interval of the overfitting check (steps)")
    p.add_argument("--lr", type=float, default=1e-3, help="learning rate of the overfitting check")
    p.add_argument("--lambda-contrastive", type=float, default=5.0,
                   help="λP = λN of the overfitting check (default 5: at the paper's 0.5 the Dice term collapses the "
                   "descriptors of the lite head on 4 pairs, see docs/TRAINING.md)")
    p.add_argument("--output-dir", help="keep the run here (default: a temporary folder)")
    p.add_argument("--json", help="also write the numbers to this JSON file")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="extra recipe overrides")


def _timer():
    from lightning.pytorch.callbacks import Callback

    class StepTimer(Callback):
        def __init__(self) -> None:
            self.ends: list[float] = []
            self.cpu_ends: list[float] = []

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            self.ends.append(time.perf_counter())
            self.cpu_ends.append(time.process_time())

    return StepTimer()


def _base(args: argparse.Namespace, out: Path) -> list[str]:
    return [
        f"data.root={args.dataset}", f"data.split={args.split}", f"model.crop_size={args.crop}",
        f"optim.batch_size={args.batch_size}", f"output_dir={out}", "trainer.progress_bar=false",
        "trainer.accelerator=cpu", "trainer.log_every_n_steps=1",
    ]


def throughput(args: argparse.Namespace, root: Path) -> dict:
    from horyon.train.config import load_train_config
    from horyon.train.run import train

    warmup = max(1, args.warmup)  # the first step ends the setup; timing starts after it
    n = warmup + args.steps
    rows = {}
    for cached in (False, True):
        out = root / ("cached" if cached else "images")
        timer = _timer()
        over = _base(args, out) + [f"data.num_pairs={args.pairs}", "data.val_fraction=0", f"optim.max_steps={n}",
                                   f"cache.enabled={str(cached).lower()}", "cache.copies=2", *args.overrides]
        cfg = load_train_config(None, over)
        t0 = time.perf_counter()
        result = train(cfg, progress=False, extra_callbacks=[timer])
        ends = timer.ends
        if len(ends) <= warmup:
            raise RuntimeError(f"only {len(ends)} steps ran; need more than --warmup {warmup}")
        s_per_step = (ends[-1] - ends[warmup - 1]) / (len(ends) - warmup)
        cpu_per_step = (timer.cpu_ends[-1] - timer.cpu_ends[warmup - 1]) / (len(ends) - warmup)
        rows["cached" if cached else "images"] = {
            "s_per_step": s_per_step,
            "pairs_per_s": args.batch_size / s_per_step,
            "cpu_s_per_step": cpu_per_step,  # process CPU time: with 1 thread, the step's cost on an idle core
            "setup_s": ends[0] - t0,  # pairs, GT-match filtering, model load, cache build (cached mode), first step
            "steps": result.global_step,
        }
    return rows


def overfit(args: argparse.Namespace, out: Path) -> dict:
    from horyon.train.config import load_train_config
    from horyon.train.run import train

    over = _base(args, out) + [
        f"data.num_pairs={args.overfit_pairs}", "data.val_on_train=true", f"optim.max_steps={args.overfit_steps}",
        f"optim.lr={args.lr}", f"loss.lambda_pos={args.lambda_contrastive}", f"loss.lambda_neg={args.lambda_contrastive}",
        f"trainer.val_every_n_steps={args.val_every}", "cache.enabled=true", "cache.copies=1",
        "augment.hflip_p=0", "augment.vflip_p=0", f"trainer.checkpoint_every_n_steps={args.val_every}", *args.overrides,
    ]
    cfg = load_train_config(None, over)
    result = train(cfg, progress=False)
    return {"history": result.history, "wall_s": result.wall_s, "steps": result.global_step, "pairs": result.num_train_pairs}


def run(args: argparse.Namespace) -> int:
    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    keep = Path(args.output_dir) if args.output_dir else None
    with tempfile.TemporaryDirectory(prefix="horyon-bench-train-") as tmp:
        root = keep or Path(tmp)
        if args.overfit:
            res = overfit(args, root / "overfit")
            print(f"overfitting check: {res['pairs']} pairs, {res['steps']} steps, {res['wall_s']:.0f} s wall, "
                  f"crop {args.crop}, batch {args.batch_size}, lr {args.lr}, λP = λN = {args.lambda_contrastive}, "
                  f"{torch.get_num_threads()} threads")
            print(f"{'step':>6} {'loss':>8} {'l_mask':>8} {'l_pos':>8} {'l_neg':>8} {'precision':>9} {'mIoU':>6} {'s/step':>7}")
            for h in res["history"]:
                print(f"{h['step']:>6} {h['loss']:>8.4f} {h['loss_mask']:>8.4f} {h['loss_pos']:>8.4f} {h['loss_neg']:>8.4f} "
                      f"{h['precision']:>9.3f} {h['miou']:>6.3f} {h.get('s_per_step', float('nan')):>7.2f}")
            last = res["history"][-1]
            ok = last["precision"] > 0.8 and last["miou"] > 0.8
            print(f"final: precision {last['precision']:.3f} (> 0.8 needed), mIoU {last['miou']:.3f} (> 0.8 needed): {'PASS' if ok else 'FAIL'}")
            payload = {"mode": "overfit", **res, "pass": ok}
        else:
            rows = throughput(args, root)
            print(f"training throughput, crop {args.crop} (features {args.crop // 2}²), batch {args.batch_size} pairs, "
                  f"{torch.get_num_threads()} threads, {args.steps} timed steps after {args.warmup}")
            for name, r in rows.items():
                print(f"  {name:>7}: {r['pairs_per_s']:6.2f} pairs/s  ({r['s_per_step']:.2f} s/step wall, "
                      f"{r['cpu_s_per_step']:.2f} s/step CPU; setup {r['setup_s']:.0f} s)")
            payload = {"mode": "throughput", "crop": args.crop, "batch_size": args.batch_size, **rows}
            ok = True
    if args.json:
        from horyon.io.images import atomic_write_text

        atomic_write_text(args.json, json.dumps(payload, indent=1))
    return 0 if ok else 1
