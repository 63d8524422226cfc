"""Lightning training of the Horyon head (fusion + decoder + mask head; encoders frozen).

:class:`HoryonTrainModule` wraps a :class:`horyon.model.horyon.HoryonModel`: Adam (lr 1e-4, weight decay
5e-4) with a per-step cosine schedule to 1e-5 over the whole run; logs the loss terms, and on validation
the match precision (predicted matches agreeing within 1 cm in 3D under the GT pose) and the mIoU of the
predicted masks. :class:`HoryonDataModule` serves :class:`horyon.train.data.PairDataset` batches, with
images (encoders run in the step) or cached encoder maps (:mod:`horyon.train.cache`).

Checkpoints are Lightning's (for resume; the frozen encoder's weights are left out, they come from their
packages) and are loaded with ``weights_only=True``: they hold only tensors and plain values. The
shareable artefact is the head-only safetensors file written by :meth:`HoryonModel.save`.

Multi-GPU / multi-node: set ``trainer.accelerator=gpu trainer.devices=4 trainer.strategy=ddp`` (and
``trainer.num_nodes=N``); Lightning launches and synchronises the processes, the sampler shards the
pairs, validation metrics are averaged across ranks (``sync_dist``). See docs/TRAINING.md.
"""

from __future__ import annotations

import math
import time
from typing import Any

import lightning as L
import torch

from horyon.model.config import HoryonConfig, LossConfig
from horyon.model.encoders.base import EncoderOutput
from horyon.train.config import TrainConfig
from horyon.train.data import PairDataset, collate_pairs
from horyon.train.metrics import score_pair

ENCODER_PREFIX = "model.encoder."


class HoryonTrainModule(L.LightningModule):
    """Only plain values go into ``hparams`` (the checkpoint must load with ``weights_only=True``)."""

    def __init__(
        self,
        model_config: dict,
        loss_config: dict,
        lr: float = 1e-4,
        weight_decay: float = 5e-4,
        lr_min: float = 1e-5,
        precision_threshold_m: float = 0.01,
        max_matches: int = 2000,
        seed: int = 0,
        encoder: torch.nn.Module | None = None,
        ema_decay: float = 0.0,
        ema_start_step: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["encoder"])
        from horyon.model.horyon import HoryonModel

        self.model = HoryonModel(HoryonConfig.from_dict(model_config), encoder=encoder)
        self.ema: torch.optim.swa_utils.AveragedModel | None = None
        if ema_decay > 0:
            # exponential moving average of the head's weights (and buffers), updated after each step from
            # ema_start_step on; validation and the exported model use it. Saved in the checkpoint's state_dict.
            from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

            self.ema = AveragedModel(self.model.head, multi_avg_fn=get_ema_multi_avg_fn(ema_decay), use_buffers=True)
            self.ema.requires_grad_(False)
        self.loss_cfg = LossConfig.from_dict(loss_config)
        self.history: list[dict] = []  # validation curve: step → loss terms, precision, mIoU
        self._val: list[dict] = []
        self._val_losses: list[dict] = []
        self._t_step: float | None = None
        self._step_times: list[float] = []

    # --- forward -------------------------------------------------------------------------------

    def _encoder_output(self, batch: dict) -> EncoderOutput:
        """Both views stacked as one batch of 2B: (A items, then Q items)."""
        if "enc_a" in batch:
            maps = {n: torch.cat([batch["enc_a"][n], batch["enc_q"][n]]) for n in batch["enc_a"]}
            text, text_mask = _cat_text(batch["text_a"], batch["text_mask_a"], batch["text_q"], batch["text_mask_q"])
            return EncoderOutput(maps["fusion"], [maps["s8"], maps["s4"], maps["s2"]], text, text_mask)
        images = torch.cat([batch["rgb_a"], batch["rgb_q"]])
        return self.model.encode(images, list(batch["prompt"]) * 2)

    def averaging(self) -> bool:
        """Whether the EMA holds weights yet (then it stands in for the head in validation and export)."""
        return self.ema is not None and int(self.ema.n_averaged) > 0

    def export_model(self):
        """The model to ship: the trained head, or its EMA once averaging has started (shares the encoder)."""
        if not self.averaging():
            return self.model
        from horyon.model.horyon import HoryonModel

        model = HoryonModel(self.model.config, encoder=self.model.encoder)
        model.head.load_state_dict(self.ema.module.state_dict())
        return model

    def _forward_pair(self, batch: dict, averaged: bool = False):
        enc = self._encoder_output(batch)
        out = self.ema.module(enc) if averaged and self.averaging() else self.model.decode(enc)
        B = batch["mask_a"].shape[0]
        from horyon.model.horyon import HoryonOutput

        a = HoryonOutput(out.features[:B], out.mask_logits[:B])
        q = HoryonOutput(out.features[B:], out.mask_logits[B:])
        return a, q

    def _losses(self, batch: dict, out_a, out_q, generator: torch.Generator | None = None) -> dict:
        from horyon.model.losses import horyon_loss

        matches = list(zip(batch["idx_a"], batch["idx_q"]))
        return horyon_loss(out_a, out_q, batch["mask_a"], batch["mask_q"], matches, self.loss_cfg, generator=generator)

    # --- steps -----------------------------------------------------------------------------------

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        out_a, out_q = self._forward_pair(batch)
        g = torch.Generator().manual_seed(int(self.hparams.seed) * 1_000_003 + int(self.global_step))  # CPU draws
        losses = self._losses(batch, out_a, out_q, g)
        B = batch["mask_a"].shape[0]
        self.log_dict({f"train/{k}": v.detach() for k, v in losses.items()}, batch_size=B, prog_bar=False)
        self.log("train/lr", self.optimizers().param_groups[0]["lr"], batch_size=B)
        return losses["loss"]

    def on_train_epoch_start(self) -> None:
        dm = self.trainer.datamodule
        if dm is not None:
            dm.train_set.set_epoch(self.current_epoch)  # workers are re-created per epoch and see it

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        self._t_step = time.perf_counter()

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        super().optimizer_step(*args, **kwargs)
        # here, not in on_train_batch_end: callbacks (the checkpoint) run before the module's batch-end hook.
        # global_step still counts the steps before this one, so this is step global_step + 1.
        if self.ema is not None and self.global_step + 1 >= int(self.hparams.ema_start_step):
            self.ema.update_parameters(self.model.head)

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        if self._t_step is not None:
            self._step_times.append(time.perf_counter() - self._t_step)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        out_a, out_q = self._forward_pair(batch, averaged=True)
        g = torch.Generator().manual_seed(int(self.hparams.seed) + batch_idx)
        losses = self._losses(batch, out_a, out_q, g)
        B = batch["mask_a"].shape[0]
        for i in range(B):
            s = score_pair(
                out_a.features[i], out_q.features[i], out_a.mask_logits[i, 0], out_q.mask_logits[i, 0],
                batch["mask_a"][i], batch["mask_q"][i], batch["depth_a"][i], batch["depth_q"][i],
                batch["K_a"][i], batch["K_q"][i], batch["T_a2q_m"][i],
                threshold_m=self.hparams.precision_threshold_m,
            )
            self._val.append({"precision": s.precision, "miou": 0.5 * (s.iou_a + s.iou_q), "num_matches": s.num_matches})
        self.log_dict({f"val/{k}": v.detach() for k, v in losses.items()}, batch_size=B, sync_dist=True)
        self._val_losses.append({k: float(v) * B for k, v in losses.items()} | {"n": B})

    def on_validation_epoch_end(self) -> None:
        rows, losses = self._val, self._val_losses
        self._val, self._val_losses = [], []
        if not rows:
            return
        dev = self.device
        stats = torch.tensor(
            [sum(r["precision"] for r in rows), sum(r["miou"] for r in rows), sum(r["num_matches"] for r in rows), len(rows)],
            dtype=torch.float64, device=dev,
        )
        if self.trainer.world_size > 1:
            stats = self.trainer.strategy.reduce(stats, reduce_op="sum")
        n = float(stats[3])
        precision, miou, matches = float(stats[0]) / n, float(stats[1]) / n, float(stats[2]) / n
        if not self.trainer.sanity_checking:
            self.log_dict({"val/precision": precision, "val/miou": miou, "val/num_matches": matches}, sync_dist=False)
        total = sum(l["n"] for l in losses)
        entry = {"step": int(self.global_step), "epoch": int(self.current_epoch), "pairs": int(n),
                 "precision": precision, "miou": miou, "num_matches": matches}
        entry.update({k: sum(l[k] for l in losses) / total for k in losses[0] if k != "n"})
        if self._step_times:
            entry["s_per_step"] = sum(self._step_times) / len(self._step_times)
            self._step_times = []
        self.history = [h for h in self.history if h["step"] != entry["step"]] + [entry]

    # --- optimisation ----------------------------------------------------------------------------

    def configure_optimizers(self):
        hp = self.hparams
        opt = torch.optim.Adam(self.model.trainable_parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
        total = max(1, int(self.trainer.estimated_stepping_batches))  # the cosine schedule's length
        ratio = hp.lr_min / hp.lr

        def cosine(step: int) -> float:
            t = min(step, total) / total
            return ratio + (1.0 - ratio) * 0.5 * (1.0 + math.cos(math.pi * t))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, cosine)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # --- checkpoints: head only, plain data --------------------------------------------------------

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["state_dict"] = {k: v for k, v in checkpoint["state_dict"].items() if not k.startswith(ENCODER_PREFIX)}
        checkpoint["horyon_history"] = list(self.history)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        own = self.state_dict()
        checkpoint["state_dict"].update({k: v for k, v in own.items() if k.startswith(ENCODER_PREFIX)})
        # merge: the caller may have preloaded history.json, which also holds validations run after the save
        known = {h["step"] for h in self.history}
        self.history = sorted(self.history + [h for h in checkpoint.get("horyon_history", []) if h["step"] not in known], key=lambda h: h["step"])

    def train(self, mode: bool = True) -> "HoryonTrainModule":
        super().train(mode)
        self.model.encoder.eval()  # frozen: BatchNorm statistics stay fixed
        return self


def _cat_text(ta: torch.Tensor, ma: torch.Tensor, tq: torch.Tensor, mq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    L = max(ta.shape[1], tq.shape[1])
    pad = lambda t, m: (torch.nn.functional.pad(t, (0, 0, 0, L - t.shape[1])), torch.nn.functional.pad(m, (0, L - m.shape[1])))
    (ta, ma), (tq, mq) = pad(ta, ma), pad(tq, mq)
    return torch.cat([ta, tq]), torch.cat([ma, mq])


class HoryonDataModule(L.LightningDataModule):
    """Train / validation loaders over prepared :class:`PairDataset` objects (see :func:`horyon.train.run.prepare`)."""

    def __init__(self, train_set: PairDataset, val_set: PairDataset | None, cfg: TrainConfig) -> None:
        super().__init__()
        self.train_set, self.val_set, self.cfg = train_set, val_set, cfg

    def _loader(self, ds: PairDataset, shuffle: bool) -> torch.utils.data.DataLoader:
        g = torch.Generator().manual_seed(self.cfg.seed)
        nw = int(self.cfg.data.num_workers)
        return torch.utils.data.DataLoader(
            ds, batch_size=self.cfg.optim.batch_size, shuffle=shuffle, collate_fn=collate_pairs,
            num_workers=nw, persistent_workers=False, generator=g, drop_last=False,
        )

    def train_dataloader(self) -> torch.utils.data.DataLoader:
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> torch.utils.data.DataLoader | list:
        return [] if self.val_set is None else self._loader(self.val_set, shuffle=False)
