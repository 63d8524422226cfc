"""``horyon train-region-scorer``: train the region scorer on depth proposals of synthetic scenes, resumably.

Data: every view of the training datasets (``horyon synth``) is shown, with probability
``camera_look``, under a random camera look (:mod:`horyon.synth.camera_look`); its depth
proposals (:mod:`horyon.localise.depth_proposals`) get descriptors
(:func:`~horyon.model.region_scorer.region_descriptors`), and each annotated target is matched to
the proposal that covers its visible mask best (mask IoU ≥ ``min_iou``; targets without one are
never asked for). The descriptors are cached in ``output_dir/regions.pt``.

A sample is (view, prompt, answer), drawn as for the heat-map localiser
(:func:`~horyon.train.localiser_data.draw_samples`): a present target's prompt with its region,
or an absent object's / a misleading prompt with the answer "not here". Loss: cross-entropy over
the view's regions and "not here" (:func:`~horyon.model.region_scorer.scorer_loss`); with
``model.members`` > 1 every member gets its own batch each step and their losses are summed.
Datasets are merged with object keys that keep their ids apart
(:func:`~horyon.train.localiser_data.training_views`). ``output_dir/state.pt`` is written every
``save_every`` steps; ``--resume`` continues from it and
draws the batches the uninterrupted run would have (from ``(seed, step)``).
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from horyon.io.images import atomic_write_bytes
from horyon.localise.depth_proposals import DepthProposalOptions, depth_proposals, proposal_descriptors
from horyon.model.region_scorer import RegionScorer, RegionScorerConfig, head_members, scorer_loss
from horyon.train.localiser_data import SampleMix, ViewTargets, draw_samples, training_views
from horyon.train.run_state import HeadRecipe, load_state, prepare_run_dir, save_state


@dataclass
class RegionScorerTrainConfig(HeadRecipe):
    """One region-scorer training run (``configs/region_scorer.yaml``)."""

    data: list[str] = field(default_factory=list)
    val_data: str | None = None
    split: str = "train"
    output_dir: str = "runs/region-scorer"
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    camera_look: float = 0.5
    min_iou: float = 0.5
    save_every: int = 500
    seed: int = 0
    threads: int = 0
    mix: SampleMix = field(default_factory=SampleMix)
    proposals: DepthProposalOptions = field(default_factory=DepthProposalOptions)
    model: RegionScorerConfig = field(default_factory=RegionScorerConfig)


def load_region_scorer_config(path: str | Path | None, overrides: list[str] | None = None) -> RegionScorerTrainConfig:
    """Read a YAML recipe (defaults when ``path`` is None) and apply ``key=value`` overrides."""
    return RegionScorerTrainConfig.load(path, overrides)


@dataclass
class RegionViews:
    """Per view: region descriptors (P, D) and, per annotated target, its region (−1: none);
    ``targets`` in :func:`draw_samples`' form (a target without a region has visibility 0)."""

    descriptors: list[torch.Tensor]
    regions: list[list[int]]
    targets: list[ViewTargets]
    prompts: dict[int, dict[str, str]]

    def __len__(self) -> int:
        return len(self.targets)


def matched_regions(labels: np.ndarray, n: int, masks: list[np.ndarray], min_iou: float) -> list[int]:
    """For each (H, W) bool mask, the region 0…n−1 of best mask IoU if ≥ ``min_iou``, else −1."""
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    out = []
    for m in masks:
        inter = np.bincount(labels[m], minlength=n + 1)[1:]
        iou = inter / np.maximum(areas + m.sum() - inter, 1)
        k = int(np.argmax(iou)) if n else -1
        out.append(k if n and iou[k] >= min_iou else -1)
    return out


def build_region_views(cfg: RegionScorerTrainConfig, scorer: RegionScorer, progress: bool = True) -> RegionViews:
    """Descriptors and matches of every training view (see the module doc)."""
    from horyon.synth.camera_look import apply_camera_look

    views, prompts = training_views([Path(r) for r in cfg.data], cfg.split)
    out = RegionViews([], [], [], prompts)
    for index, (ds, s, im, key_offset) in enumerate(tqdm(views, desc="region descriptors", unit="view", disable=not progress)):
        frame = ds.frame(s, im)
        rgb = frame.rgb
        rng = np.random.default_rng([cfg.seed, index])
        if rng.random() < cfg.camera_look:
            rgb = apply_camera_look(rgb, rng)
        props = depth_proposals(frame.depth_m, np.asarray(frame.intrinsics.K), cfg.proposals)
        insts = ds.instances(s, im)
        regions = matched_regions(props.labels, len(props), [ds.mask(s, im, i.inst) > 0 for i in insts], cfg.min_iou)
        d = (proposal_descriptors(scorer, rgb, frame.depth_m, np.asarray(frame.intrinsics.K), props) if len(props)
             else np.zeros((0, cfg.model.descriptor_dim), np.float32))
        out.descriptors.append(torch.from_numpy(d))
        out.regions.append(regions)
        visib = [float(ds.visible_fraction(s, im, i.inst)) if k >= 0 else 0.0 for i, k in zip(insts, regions)]
        out.targets.append(ViewTargets([key_offset + int(i.obj_id) for i in insts], torch.zeros(0), visib))
    return out


def _cached_region_views(path: Path, cfg: RegionScorerTrainConfig, scorer: RegionScorer, progress: bool) -> RegionViews:
    if path.is_file():
        d = torch.load(path, map_location="cpu", weights_only=True)
        targets = [ViewTargets(list(o), torch.zeros(0), list(v)) for o, v in zip(d["obj_ids"], d["visib"])]
        prompts = {int(k): dict(v) for k, v in d["prompts"].items()}
        return RegionViews(list(d["descriptors"]), [list(r) for r in d["regions"]], targets, prompts)
    views = build_region_views(cfg, scorer, progress)
    buf = io.BytesIO()
    torch.save({
        "descriptors": views.descriptors, "regions": views.regions, "obj_ids": [t.obj_ids for t in views.targets],
        "visib": [t.visib for t in views.targets], "prompts": {str(k): v for k, v in views.prompts.items()},
    }, buf)
    atomic_write_bytes(path, buf.getvalue())
    return views


def collate_regions(views: RegionViews, samples: list[tuple[int, str, int]], scorer: RegionScorer,
                    text_cache: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(descriptors (B, P, D) zero-padded, valid (B, P), sentences (B, T), answers (B,) with −1 = "not here")."""
    P = max(1, max(views.descriptors[v].shape[0] for v, _, _ in samples))
    D = scorer.config.descriptor_dim
    d = torch.zeros(len(samples), P, D)
    valid = torch.zeros(len(samples), P, dtype=torch.bool)
    answer = torch.full((len(samples),), -1, dtype=torch.long)
    for b, (v, _, k) in enumerate(samples):
        n = views.descriptors[v].shape[0]
        d[b, :n] = views.descriptors[v].float()
        valid[b, :n] = True
        if k >= 0:
            answer[b] = views.regions[v][k]
    new = sorted({p for _, p, _ in samples if p not in text_cache})
    for i in range(0, len(new), 64):
        for p, e in zip(new[i:i + 64], scorer.sentence(new[i:i + 64])):
            text_cache[p] = e
    return d, valid, torch.stack([text_cache[p] for _, p, _ in samples]), answer


@dataclass
class RegionScorerTrainResult:
    output_dir: Path
    checkpoint: Path
    steps: int
    wall_s: float


def train_region_scorer(cfg: RegionScorerTrainConfig, resume: bool = False, progress: bool = True) -> RegionScorerTrainResult:
    """Train (or continue) the region scorer of ``cfg``; returns the exported checkpoint's path."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.output_dir)
    prepare_run_dir(out, cfg.to_dict(), resume)
    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)
    scorer = RegionScorer(cfg.model)
    views = _cached_region_views(out / "regions.pt", cfg, scorer, progress)
    head = scorer.head.train()
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, wall_before = 0, 0.0
    if resume:
        step, wall_before = load_state(out, head, opt)
    t_resume = time.perf_counter()
    text_cache: dict[str, torch.Tensor] = {}

    bar = tqdm(total=cfg.steps, initial=step, desc="training region scorer", unit="step", disable=not progress)
    members = head_members(head)
    while step < cfg.steps:
        for g in opt.param_groups:
            g["lr"] = float(cfg.lr * 0.5 * (1 + np.cos(np.pi * step / cfg.steps)))
        loss = torch.zeros(())
        for k, member in enumerate(members):  # each member its own batches
            rng = np.random.default_rng([cfg.seed, step] if k == 0 else [cfg.seed, step, k])
            d, valid, text, answer = collate_regions(views, draw_samples(views, cfg.batch_size, cfg.mix, rng), scorer, text_cache)
            loss = loss + scorer_loss(member(d, valid, text), answer)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.3f}")
        if step % cfg.save_every == 0 or step == cfg.steps:
            save_state(out, head, opt, step, wall_before + time.perf_counter() - t_resume)
    bar.close()
    wall = wall_before + time.perf_counter() - t_resume
    setup_s = t_resume - t_start
    meta = {"steps": str(step), "train_wall_s": f"{wall:.0f}", "setup_s": f"{setup_s:.0f}", "recipe": json.dumps(cfg.to_dict())}
    ckpt = scorer.save(out / "region-scorer.safetensors", overwrite=True, metadata=meta)
    return RegionScorerTrainResult(out, ckpt, step, wall + setup_s)
