"""One training run: prepare pairs (and the encoder cache), fit with Lightning, export the head.

Output directory (``output_dir``)::

    config.yaml              the resolved recipe (a rerun must match it, see ``resume``)
    pairs_train.csv, pairs_val.csv   the pairs used (after dropping pairs with too few GT matches)
    checkpoints/last.ckpt    Lightning checkpoint for ``--resume`` (head + optimiser + loop state; tensors and
                             plain values only, loaded with ``weights_only=True``)
    horyon-head.safetensors  the exported model (:meth:`HoryonModel.save`; load with ``HoryonModel.load``)
    history.json             validation curve: step → loss terms, match precision, mIoU, s/step
    logs/                    Lightning's CSV logs (every logged value)
    cache/                   encoder cache when ``cache.enabled`` and no ``cache.dir`` is given
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text
from horyon.train.config import TrainConfig
from horyon.core.config import flatten
from horyon.data.pairs import Pair
from horyon.train.data import NAMED_VARIANTS, PairDataset, ViewLoader, count_matches, renamed_prompts

HEAD_FILE = "horyon-head.safetensors"
LAST_CKPT = "last.ckpt"
#: Config entries a resumed run may change (run length and hardware, not the model or the data).
RESUMABLE_CHANGES = ("trainer", "optim.max_steps", "optim.max_epochs", "data.num_workers", "cache.batch_size")


@dataclass
class Prepared:
    train_set: PairDataset
    val_set: PairDataset | None
    dropped: int
    cache_dir: Path | None


@dataclass
class TrainResult:
    output_dir: Path
    head_path: Path
    global_step: int
    history: list[dict]
    wall_s: float
    num_train_pairs: int


def _is_rank_zero() -> bool:
    return int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0"))) == 0


def _world_size(cfg: TrainConfig) -> int:
    devices = cfg.trainer.devices
    n = len(devices) if isinstance(devices, list) else (int(devices) if isinstance(devices, int) and devices > 0 else 1)
    return n * max(1, cfg.trainer.num_nodes)


def _write_pairs_csv(path: Path, pairs: list[Pair]) -> None:
    from horyon.data.pairs import write_pairs

    write_pairs(path, pairs)


def select_pairs(cfg: TrainConfig, dataset) -> tuple[list[Pair], list[Pair]]:
    """(train, val) pairs from the recipe: a pair list or freshly drawn pairs, split seeded."""
    from horyon.data.pairs import make_pairs, read_pairs

    d = cfg.data
    shipped = Path(d.root) / "pairs.csv"  # `horyon synth` writes one
    if d.pairs:
        pairs = read_pairs(d.pairs)
    elif shipped.is_file():
        listed = read_pairs(shipped)
        if len(listed) > d.num_pairs:
            warnings.warn(f"{shipped} lists {len(listed)} pairs and data.num_pairs = {d.num_pairs}: training uses "
                          f"the first {d.num_pairs} (set data.num_pairs={len(listed)} for all)", stacklevel=2)
        pairs = listed[: d.num_pairs]
    else:
        pairs = make_pairs(dataset, d.num_pairs, seed=cfg.seed, min_visib=d.min_visib_fract)
    if d.val_pairs:
        val = read_pairs(d.val_pairs)
    elif d.val_on_train:
        val = pairs[: d.max_val_pairs]
    else:
        order = np.random.default_rng(cfg.seed).permutation(len(pairs))
        n_val = min(d.max_val_pairs, int(round(d.val_fraction * len(pairs))))
        val = [pairs[i] for i in sorted(order[:n_val])]
        held = {p.pair_id for p in val}
        pairs = [p for p in pairs if p.pair_id not in held]
    return pairs, val[: d.max_val_pairs]


def prepare(cfg: TrainConfig, model, out: Path, progress: bool = True) -> Prepared:
    """Pairs (read back from ``out`` on resume), match-count filtering, optional encoder cache."""
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import read_pairs

    if not cfg.data.root:
        raise HoryonInputError("data.root: set the training dataset folder (BOP format, e.g. written by `horyon synth`)")
    dataset = BopDataset(cfg.data.root, cfg.data.split)
    prompts = dataset.prompts()
    loader = ViewLoader(dataset, model.config.crop_size, cfg.data.crop_margin)
    max_matches = int(cfg.loss.get("max_matches", 2000))
    train_csv, val_csv = out / "pairs_train.csv", out / "pairs_val.csv"
    dropped = 0
    if train_csv.is_file():
        train_pairs = read_pairs(train_csv)
        val_pairs = read_pairs(val_csv) if val_csv.is_file() else []
    else:
        train_pairs, val_pairs = select_pairs(cfg, dataset)
        probe = PairDataset(loader, train_pairs + val_pairs, prompts, cfg.data, None, max_matches, train=False)
        counts = count_matches(probe, progress)
        ok = {p.pair_id for p, c in zip(probe.pairs, counts) if c >= cfg.data.min_matches}
        dropped = len(probe.pairs) - len(ok)
        train_pairs = [p for p in train_pairs if p.pair_id in ok]
        val_pairs = [p for p in val_pairs if p.pair_id in ok]
        if not train_pairs:
            raise HoryonInputError(
                f"data: no training pair has >= {cfg.data.min_matches} GT matches (data.min_matches); check the dataset"
            )
        if _is_rank_zero():
            _write_pairs_csv(train_csv, train_pairs)
            if val_pairs:
                _write_pairs_csv(val_csv, val_pairs)

    features, views, cache_dir = None, loader, None
    if cfg.cache.enabled:
        if _world_size(cfg) > 1:
            raise HoryonInputError("cache.enabled is for single-process (CPU) training; disable it with devices > 1")
        from horyon.train.cache import build_cache, cache_fingerprint

        cache_dir = Path(cfg.cache.dir) if cfg.cache.dir else out / "cache"
        all_views = sorted({v for p in train_pairs + val_pairs for v in (p.view_a, p.view_q)})
        variants = set(cfg.data.prompt_variants) | {cfg.data.val_prompt_variant}
        texts = [PairDataset.prompt_text(prompts, p.obj_id, v) for p in train_pairs + val_pairs for v in variants]
        if cfg.data.rename > 0:  # the renamed prompts training may draw
            named = [v for v in cfg.data.prompt_variants if v in NAMED_VARIANTS]
            objects = sorted({p.obj_id for p in train_pairs})
            texts += [t for o in objects for v in named for t in renamed_prompts(prompts, o, v, cfg.data.rename_choices)]
        fp = cache_fingerprint(model.config.to_dict(), cfg.data.crop_margin, cfg.cache, cfg.augment,
                               f"{Path(cfg.data.root).resolve()}:{cfg.data.split}", cfg.seed)
        features = build_cache(model, loader, all_views, texts, cache_dir, cfg.cache, cfg.augment, fp, cfg.seed, progress=progress)
        views = features.views
    train_set = PairDataset(views, train_pairs, prompts, cfg.data, cfg.augment, max_matches, features, train=True, seed=cfg.seed)
    val_set = PairDataset(views, val_pairs, prompts, cfg.data, None, max_matches, features, train=False, seed=cfg.seed) if val_pairs else None
    return Prepared(train_set, val_set, dropped, cache_dir)


def _check_run_dir(cfg: TrainConfig, out: Path, resume: bool) -> Path | None:
    """Refuse to mix runs: a new run needs an empty output dir, a resumed one the same recipe."""
    saved = out / "config.yaml"
    ckpt = out / "checkpoints" / LAST_CKPT
    if not resume:
        if saved.is_file() or ckpt.is_file():
            raise HoryonInputError(f"output_dir {out} already holds a run; pass --resume to continue it or choose another output_dir")
        return None
    if not ckpt.is_file():
        raise HoryonInputError(f"--resume: no checkpoint {ckpt}")
    if saved.is_file():
        old, new = flatten(yaml.safe_load(saved.read_text())), flatten(cfg.to_dict())
        changed = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k) and not k.startswith(RESUMABLE_CHANGES)]
        if changed:
            raise HoryonInputError(f"--resume: the recipe differs from {saved} in {changed}; only {list(RESUMABLE_CHANGES)} may change")
    return ckpt


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True, extra_callbacks: list | None = None, encoder=None) -> TrainResult:
    """Run (or resume) the recipe ``cfg``; returns the exported head and the validation curve."""
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger

    from horyon.model.config import HoryonConfig, LossConfig
    from horyon.train.module import HoryonDataModule, HoryonTrainModule

    t0 = time.perf_counter()
    out = Path(cfg.output_dir)
    if _is_rank_zero():
        ckpt = _check_run_dir(cfg, out, resume)
        out.mkdir(parents=True, exist_ok=True)
    else:  # a DDP worker Lightning re-launched: rank 0 has checked and created the folder already
        ckpt = out / "checkpoints" / LAST_CKPT if resume else None
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    model_cfg = HoryonConfig.from_dict(cfg.model)
    loss_cfg = LossConfig.from_dict(cfg.loss)

    module = HoryonTrainModule(model_cfg.to_dict(), loss_cfg.to_dict(), cfg.optim.lr, cfg.optim.weight_decay,
                               cfg.optim.lr_min, seed=cfg.seed, max_matches=loss_cfg.max_matches, encoder=encoder,
                               ema_decay=cfg.optim.ema_decay, ema_start_step=cfg.optim.ema_start_step)
    prep = prepare(cfg, module.model, out, progress)
    if resume and (out / "history.json").is_file():
        module.history = json.loads((out / "history.json").read_text())
    if _is_rank_zero() and not resume:
        atomic_write_text(out / "config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False))

    t = cfg.trainer
    every = {"every_n_train_steps": t.checkpoint_every_n_steps} if t.checkpoint_every_n_steps > 0 else {"every_n_epochs": 1}
    callbacks = [ModelCheckpoint(dirpath=out / "checkpoints", save_last=True, save_top_k=0, **every), ExportCallback(out, cfg)]
    val_kwargs: dict = {"limit_val_batches": 0} if prep.val_set is None else {}
    if prep.val_set is not None and t.val_every_n_steps > 0:
        val_kwargs = {"val_check_interval": t.val_every_n_steps, "check_val_every_n_epoch": None}
    trainer = L.Trainer(
        max_epochs=-1 if cfg.optim.max_steps > 0 else cfg.optim.max_epochs,
        max_steps=cfg.optim.max_steps,
        accelerator=t.accelerator, devices=t.devices, num_nodes=t.num_nodes, strategy=t.strategy, precision=t.precision,
        log_every_n_steps=t.log_every_n_steps, gradient_clip_val=t.gradient_clip_val or None,
        enable_progress_bar=t.progress_bar and progress, enable_model_summary=False,
        num_sanity_val_steps=-1 if prep.val_set is not None else 0,
        logger=CSVLogger(out, name="logs", flush_logs_every_n_steps=max(1, t.log_every_n_steps)), default_root_dir=out,
        callbacks=callbacks + list(extra_callbacks or []), **val_kwargs,
    )
    dm = HoryonDataModule(prep.train_set, prep.val_set, cfg)
    trainer.fit(module, datamodule=dm, ckpt_path=ckpt, weights_only=True)
    if prep.val_set is not None and (not module.history or module.history[-1]["step"] != trainer.global_step):
        trainer.validate(module, datamodule=dm, verbose=False)  # the curve always ends at the last step
    head = export_head(module, out, cfg, trainer.global_step)
    write_history(out, module.history)
    return TrainResult(out, head, int(trainer.global_step), list(module.history), time.perf_counter() - t0, len(prep.train_set))


def export_head(module, out: Path, cfg: TrainConfig, step: int) -> Path:
    """Write the head-only safetensors (the EMA head when ``optim.ema_decay`` > 0; the model config and the
    training step in its metadata)."""
    meta = {"global_step": str(step), "train_config": json.dumps(cfg.to_dict())}
    return module.export_model().save(out / HEAD_FILE, overwrite=True, metadata=meta)


def write_history(out: Path, history: list[dict]) -> None:
    atomic_write_text(out / "history.json", json.dumps(sorted(history, key=lambda h: h["step"]), indent=1))


def _callback_base():
    from lightning.pytorch.callbacks import Callback

    return Callback


class ExportCallback(_callback_base()):
    """Keep ``horyon-head.safetensors`` and ``history.json`` in step with every checkpoint (rank 0 only)."""

    def __init__(self, out: Path, cfg: TrainConfig) -> None:
        self.out, self.cfg = out, cfg

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict) -> None:
        if trainer.is_global_zero:
            export_head(pl_module, self.out, self.cfg, trainer.global_step)
            write_history(self.out, pl_module.history)

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.is_global_zero and not trainer.sanity_checking:
            write_history(self.out, pl_module.history)
