"""``horyon train-localiser``: train the whole-image localiser head on synthetic scenes, resumably.

Loss per sample (heat logits z, target share y per stride-4 cell):
``BCE(z, y)`` averaged over cells, plus Dice on samples whose object is present, plus
``λ_peak · BCE(max z, present)``, which trains the peak probability to be the confidence that
the prompted object is in the view at all (absent and misleading prompts have empty targets).

The frozen encoders' outputs are cached once (:mod:`horyon.train.localiser_data`); only the
head trains. ``output_dir/state.pt`` (head, optimiser, step) is written every ``save_every``
steps and at the end, and ``--resume`` continues from it; batches are drawn from
``(seed, step)``, so a resumed run draws the batches the uninterrupted run would have.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from horyon.io.images import atomic_write_bytes, atomic_write_text
from horyon.model.localiser import LocaliserConfig, LocaliserModel
from horyon.train.run_state import HeadRecipe, load_state, prepare_run_dir, save_state
from horyon.train.localiser_data import EncodedViews, SampleMix, TextCache, collate, draw_samples, encode_views


@dataclass
class LocaliserTrainConfig(HeadRecipe):
    """One localiser training run (``configs/localiser.yaml``)."""

    data: list[str] = field(default_factory=list)  # BOP-format training datasets (horyon synth)
    val_data: str | None = None  # unseen synthetic objects, scored every val_every steps
    split: str = "train"
    output_dir: str = "runs/localiser"
    steps: int = 2000
    batch_size: int = 32
    lr: float = 1e-3
    min_lr: float = 5e-5
    weight_decay: float = 1e-4
    lambda_dice: float = 1.0
    lambda_peak: float = 1.0
    val_every: int = 1000
    save_every: int = 250
    seed: int = 0
    threads: int = 0  # torch threads (0 = torch's default)
    camera_look: float = 0.0  # share of training views under a random camera look (horyon.synth.camera_look)
    mix: SampleMix = field(default_factory=SampleMix)
    model: LocaliserConfig = field(default_factory=LocaliserConfig)


def load_localiser_config(path: str | Path | None, overrides: list[str] | None = None) -> LocaliserTrainConfig:
    """Read a YAML recipe (defaults when ``path`` is None) and apply ``key=value`` overrides."""
    return LocaliserTrainConfig.load(path, overrides)


def localiser_loss(logits: torch.Tensor, heat: torch.Tensor, lambda_dice: float, lambda_peak: float) -> dict[str, torch.Tensor]:
    """logits, heat (B, 1, M, M) → {"loss", "bce", "dice", "peak"} (see the module doc)."""
    bce = F.binary_cross_entropy_with_logits(logits, heat)
    present = (heat.flatten(1).amax(1) > 0).float()
    p = torch.sigmoid(logits).flatten(1)
    y = heat.flatten(1)
    dice_each = 1.0 - (2 * (p * y).sum(1) + 1.0) / (p.sum(1) + y.sum(1) + 1.0)
    dice = (dice_each * present).sum() / present.sum().clamp_min(1.0)
    peak = F.binary_cross_entropy_with_logits(logits.flatten(1).amax(1), present)
    return {"loss": bce + lambda_dice * dice + lambda_peak * peak, "bce": bce, "dice": dice, "peak": peak}


@dataclass
class LocaliserTrainResult:
    output_dir: Path
    checkpoint: Path
    steps: int
    wall_s: float
    history: list[dict]


def _lr_at(cfg: LocaliserTrainConfig, step: int) -> float:
    warm = min(1.0, (step + 1) / 100.0)
    cos = 0.5 * (1 + np.cos(np.pi * min(step, cfg.steps) / cfg.steps))
    return warm * (cfg.min_lr + (cfg.lr - cfg.min_lr) * cos)


def cached_views(path: Path, cfg: LocaliserTrainConfig, model: LocaliserModel, progress: bool) -> EncodedViews:
    """The encoded training views, from ``path`` when an earlier start of this run wrote it."""
    import io

    from horyon.train.localiser_data import MAP_KEYS, ViewTargets

    if path.is_file():
        d = torch.load(path, map_location="cpu", weights_only=True)
        targets = [ViewTargets(list(o), h, list(v)) for o, h, v in zip(d["obj_ids"], d["heat"], d["visib"])]
        prompts = {int(k): dict(v) for k, v in d["prompts"].items()}
        return EncodedViews(*(d[k] for k in MAP_KEYS), targets, prompts)
    with torch.no_grad():
        views = encode_views([Path(p) for p in cfg.data], cfg.split, model, progress=progress,
                             camera_look=cfg.camera_look, seed=cfg.seed)
    buf = io.BytesIO()
    torch.save({
        **{k: getattr(views, k) for k in MAP_KEYS},
        "obj_ids": [t.obj_ids for t in views.targets], "heat": [t.heat for t in views.targets],
        "visib": [t.visib for t in views.targets], "prompts": {str(k): v for k, v in views.prompts.items()},
    }, buf)
    atomic_write_bytes(path, buf.getvalue())
    return views


def score_views(model: LocaliserModel, root: Path, split: str, frames: int = 4) -> dict[str, float]:
    """Validation on a synthetic dataset: recall@0.5 and mean IoU with standard prompts, and the
    share of "no box" answers for prompts of absent objects (``frames`` views per scene)."""
    from horyon.data.bop import BopDataset
    from horyon.localise.scoring import score_localiser, summarise
    from horyon.localise.self_localise import SelfLocaliser

    ds = BopDataset(root, split=split)
    prompts = ds.prompt_table
    localiser = SelfLocaliser(model)
    present = summarise(score_localiser(localiser, ds, prompts.prompt_for, frames=frames))
    absent = summarise(score_localiser(localiser, ds, prompts.prompt_for, frames=frames, absent=True))
    return {"val_recall": present["recall"], "val_mean_iou": present["mean_iou"], "val_absent_no_box": absent["no_box"]}


def train_localiser(cfg: LocaliserTrainConfig, resume: bool = False, progress: bool = True) -> LocaliserTrainResult:
    """Train (or continue) the localiser head of ``cfg``; returns the exported checkpoint's path."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.output_dir)
    prepare_run_dir(out, cfg.to_dict(), resume)
    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)
    model = LocaliserModel(cfg.model)
    views = cached_views(out / "views.pt", cfg, model, progress)
    text = TextCache(model.encoder.text_encoder)
    head = model.head.train()
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, history, wall_before = 0, [], 0.0
    if resume:
        step, wall_before = load_state(out, head, opt)
        history = json.loads((out / "history.json").read_text()) if (out / "history.json").is_file() else []
    t_resume = time.perf_counter()

    def checkpoint_state() -> None:
        save_state(out, head, opt, step, wall_before + time.perf_counter() - t_resume)
        atomic_write_text(out / "history.json", json.dumps(history, indent=2) + "\n")

    bar = tqdm(total=cfg.steps, initial=step, desc="training localiser", unit="step", disable=not progress)
    while step < cfg.steps:
        rng = np.random.default_rng([cfg.seed, step])
        enc, cues, heat = collate(views, draw_samples(views, cfg.batch_size, cfg.mix, rng), text)
        for g in opt.param_groups:
            g["lr"] = float(_lr_at(cfg, step))
        losses = localiser_loss(head(enc, cues), heat, cfg.lambda_dice, cfg.lambda_peak)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{losses['loss'].item():.3f}")
        if not progress and step % 50 == 0:
            print(f"step {step}/{cfg.steps} loss {losses['loss'].item():.4f} ({time.perf_counter() - t_resume:.0f} s)", flush=True)
        if cfg.val_data and (step % cfg.val_every == 0 or step == cfg.steps):
            head.eval()
            scores = score_views(model, Path(cfg.val_data), cfg.split)
            head.train()
            history.append({"step": step, "loss": losses["loss"].item(), **scores})
            tqdm.write(f"step {step}: {json.dumps(history[-1])}")
        if step % cfg.save_every == 0 or step == cfg.steps:
            checkpoint_state()
    bar.close()
    wall = wall_before + time.perf_counter() - t_resume
    setup_s = t_resume - t_start
    head.eval()
    meta = {"steps": str(step), "train_wall_s": f"{wall:.0f}", "setup_s": f"{setup_s:.0f}", "recipe": json.dumps(cfg.to_dict())}
    ckpt = model.save(out / "localiser.safetensors", overwrite=True, metadata=meta)
    return LocaliserTrainResult(out, ckpt, step, wall + setup_s, history)


__all__ = ["EncodedViews", "LocaliserTrainConfig", "LocaliserTrainResult", "load_localiser_config", "localiser_loss", "train_localiser"]
