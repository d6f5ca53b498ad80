"""The training loop: AdamW, linear warmup, grad-norm clip, checkpoints and exact resume."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from dtbench.data.format import Trajectories, load
from dtbench.data.sampler import Batch, SegmentSampler, state_stats, top_episodes
from dtbench.device import (
    autocast,
    bf16_kernels,
    kernels_name,
    pick_device,
    precision_name,
    use_bf16,
)
from dtbench.errors import UserError
from dtbench.fsutil import check_out_path, save_torch, write_json, write_with
from dtbench.models import build_model, count_parameters
from dtbench.models.config import reads_history
from dtbench.models.registry import resolve as resolve_model
from dtbench.provenance import command_line, machine, package_versions, utc_now
from dtbench.train.checkpoint import read_checkpoint
from dtbench.train.config import TrainConfig
from dtbench.train.rundir import (
    CHECKPOINT,
    METRICS,
    RUN_JSON,
    WEIGHTS,
    bf16_kernels_of,
    content_fingerprint,
    kept_weights,
    precisions,
    read_metrics,
    read_run,
    run_config,
    same_dataset,
    training_seconds,
)

METRIC_FIELDS = ("step", "loss", "lr", "steps_per_s", "elapsed_s")
EVALS = "evals.csv"


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    # Decay weight matrices only: decaying biases and norm gains just fights the fit (nanoGPT).
    decay = [p for p in model.parameters() if p.dim() >= 2]
    no_decay = [p for p in model.parameters() if p.dim() < 2]
    groups = [
        {"params": decay, "weight_decay": cfg.weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=cfg.lr, foreach=True)


def warmup_lambda(warmup: int) -> Callable[[int], float]:
    return lambda step: min(1.0, (step + 1) / warmup) if warmup > 0 else 1.0


def action_loss(pred: torch.Tensor, batch: Batch) -> torch.Tensor:
    """MSE on the actions of real (unpadded) steps, as DT's `action_preds[mask > 0]`."""
    mask = batch.mask
    err = F.mse_loss(pred.float(), batch.actions, reduction="none").mean(-1)
    return (err * mask).sum() / mask.sum()


class TrainingRun:
    """A run directory being trained: fresh, or resumed from its checkpoint."""

    def __init__(
        self,
        run: Path,
        cfg: TrainConfig,
        data: Trajectories,
        meta: dict[str, Any],
        bf16: str | None = None,
    ):
        """`bf16` (auto, on, off) overrides the config's setting for this process only (a
        study's `--bf16`: the precision of an env's cells on a machine whose auto differs)."""
        self.run, self.cfg, self.meta = Path(run), cfg, meta
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        self.device = pick_device(cfg.device)
        self.bf16 = use_bf16(bf16 or cfg.bf16, self.device)
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.model, meta.get("model_source")).to(self.device)
        self.own_loss = callable(getattr(self.model, "loss", None))
        episodes = (
            None if cfg.top_percent >= 100 else top_episodes(data.episode_returns, cfg.top_percent)
        )
        self.sampler = SegmentSampler(
            data,
            cfg.model.context,
            meta["rtg_scale"],
            np.asarray(meta["state_mean"], np.float32),
            np.asarray(meta["state_std"], np.float32),
            episodes=episodes,
            seed=cfg.seed,
        )
        if cfg.model.rtg_clip == "data":  # the conditioning return stays in the data's range
            bounds = [float(self.sampler.rtg.min()), float(self.sampler.rtg.max())]
            self.model.rtg_bounds.copy_(torch.tensor(bounds))
        self.optimizer = make_optimizer(self.model, cfg)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, warmup_lambda(cfg.warmup_steps)
        )
        self.step = 0
        self.elapsed_before = 0.0  # training seconds of the steps before a resume
        self.tensorboard = None  # an optional SummaryWriter, beside metrics.csv

    # -- checkpoints --------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        state = {
            "step": self.step,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "sampler_rng": json.dumps(self.sampler.get_state()),
        }
        if self.device.type == "cuda":
            state["cuda_rng"] = torch.cuda.get_rng_state(self.device)
        save_torch(self.run / CHECKPOINT, state)

    def load_checkpoint(self) -> None:
        ckpt = read_checkpoint(self.run / CHECKPOINT, map_location=self.device)
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["torch_rng"].cpu())
        if "cuda_rng" in ckpt and self.device.type == "cuda":
            torch.cuda.set_rng_state(ckpt["cuda_rng"].cpu(), self.device)
        self.sampler.set_state(json.loads(ckpt["sampler_rng"]))
        self.step = int(ckpt["step"])
        self._trim_metrics()

    def _trim_metrics(self) -> None:
        """Drop metrics rows logged after the checkpoint: the resumed run logs them again."""
        path = self.run / METRICS
        if not path.exists():
            return
        with open(path) as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= self.step]
        self.elapsed_before = training_seconds(
            [{k: float(r[k]) for k in ("step", "steps_per_s")} for r in rows]
        )
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
            w.writeheader()
            w.writerows(rows)

    # -- the loop -----------------------------------------------------------------------
    def train(self, progress=None, on_step: Callable[[int], None] | None = None) -> dict:
        cfg = self.cfg
        self.model.train()
        metrics_path = self.run / METRICS
        new_file = not metrics_path.exists()
        task = (
            progress.add_task(
                "train", total=cfg.steps, completed=self.step, loss=float("nan"), sps=0.0
            )
            if progress
            else None
        )
        t_start = time.perf_counter()
        t_log, step_log, loss_sum, n_loss = t_start, self.step, 0.0, 0
        start_step = self.step
        with open(metrics_path, "a", newline="") as mf, bf16_kernels(self.device, self.bf16):
            writer = csv.DictWriter(mf, fieldnames=METRIC_FIELDS)
            if new_file:
                writer.writeheader()
            while self.step < cfg.steps:
                batch = self.sampler.sample(cfg.effective_batch).to(self.device)
                with autocast(self.device, self.bf16):
                    if self.own_loss:  # a model that defines its own objective
                        loss = self.model.loss(batch).float()
                    else:
                        pred = self.model(batch.states, batch.actions, batch.rtg, batch.timesteps)
                        loss = action_loss(pred, batch)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
                self.optimizer.step()
                self.scheduler.step()
                self.step += 1
                loss_sum += loss.item()
                n_loss += 1
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    now = time.perf_counter()
                    sps = (self.step - step_log) / max(now - t_log, 1e-9)
                    writer.writerow(
                        {
                            "step": self.step,
                            "loss": f"{loss_sum / n_loss:.6f}",
                            "lr": f"{self.scheduler.get_last_lr()[0]:.6g}",
                            "steps_per_s": f"{sps:.3f}",
                            "elapsed_s": f"{self.elapsed_before + now - t_start:.2f}",
                        }
                    )
                    mf.flush()
                    if self.tensorboard is not None:
                        for key, v in (
                            ("loss", loss_sum / n_loss),
                            ("lr", self.scheduler.get_last_lr()[0]),
                            ("steps_per_s", sps),
                        ):
                            self.tensorboard.add_scalar(f"train/{key}", v, self.step)
                    if task is not None:
                        progress.update(task, completed=self.step, loss=loss_sum / n_loss, sps=sps)
                    t_log, step_log, loss_sum, n_loss = now, self.step, 0.0, 0
                if cfg.eval_every and self.step % cfg.eval_every == 0:
                    self.evaluate()
                if self.step in cfg.keep_checkpoints:
                    self.save_weights(kept_weights(self.run, self.step))
                if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                    self.save_checkpoint()
                if on_step is not None:
                    on_step(self.step)
        wall = time.perf_counter() - t_start
        return {
            "steps_run": self.step - start_step,
            "wall_s": wall,
            "steps_per_s": (self.step - start_step) / max(wall, 1e-9),
        }

    def evaluate(self) -> None:
        """Roll the current weights out at the DT paper's targets with the sweep engine and
        append a row to evals.csv. Uses no RNG of training, so resumes stay exact."""
        from dtbench.envs import get_env
        from dtbench.evaluate.policy import TrainedPolicy
        from dtbench.evaluate.rollout import run_slots

        env = get_env(self.meta["dataset"]["env_id"])
        e = self.cfg.eval_episodes
        targets = np.repeat(env.dt_targets, e)
        policy = TrainedPolicy(
            self.model,
            self.cfg,
            env.env_id,
            np.asarray(self.meta["state_mean"], np.float32),
            np.asarray(self.meta["state_std"], np.float32),
            self.meta["rtg_scale"],
            f"step {self.step}",
            self.meta,
        )
        res = run_slots(
            policy,
            targets,
            np.tile(np.arange(e), len(env.dt_targets)),
            device=str(self.device),
            bf16=self.bf16,
        )
        self.model.train()
        path = self.run / EVALS
        rows = [] if not path.exists() else path.read_text().splitlines()[1:]
        rows = [r for r in rows if int(r.split(",")[0]) < self.step]  # redone after a resume
        for tgt in env.dt_targets:
            r = res.returns[targets == tgt]
            rows.append(
                f"{self.step},{tgt},{r.mean():.3f},{r.std():.3f},{env.normalize(r.mean()):.3f},{e}"
            )
        path.write_text(
            "step,target,return_mean,return_std,normalized_mean,episodes\n" + "\n".join(rows) + "\n"
        )

    def save_weights(self, path: Path) -> None:
        from safetensors.torch import save_file

        state = {k: v.detach().cpu().contiguous() for k, v in self.model.state_dict().items()}
        write_with(path, lambda p: save_file(state, p))

    def finish(self, result: dict) -> None:
        self.save_weights(self.run / WEIGHTS)
        self.meta.update(
            status="finished",
            finished_at=utc_now(),
            steps_done=self.step,
            last_session=result,
            training_s=round(training_seconds(read_metrics(self.run)), 1),
            final_loss=_last_loss(self.run / METRICS),
        )
        write_json(self.run / RUN_JSON, self.meta)
        if self.tensorboard is not None:
            self.tensorboard.close()


def _last_loss(path: Path) -> float | None:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["loss"]) if rows else None


def new_run_meta(cfg: TrainConfig, dataset: Path, data: Trajectories, n_params: int) -> dict:
    mean, std = state_stats(data.observations)
    return {
        "dtbench_run_version": 1,
        "config": cfg.to_dict(),
        "dataset": {
            "path": str(Path(dataset).resolve()),
            "fingerprint": content_fingerprint(data),
            "env_id": data.env.env_id,
            "level": data.level,
            "transitions": data.num_transitions,
            "episodes": data.num_episodes,
            "return_max": float(data.episode_returns.max()),
            "return_min": float(data.episode_returns.min()),
            "return_mean": float(data.episode_returns.mean()),
        },
        "state_mean": mean.tolist(),
        "state_std": std.tolist(),
        "rtg_scale": data.env.rtg_scale,
        "parameters": n_params,
        "model_source": resolve_model(cfg.model.model).to_dict(),
        "package_versions": package_versions(),
        "command_line": command_line(),
        "created_at": utc_now(),
        "status": "running",
    }


def start_run(
    dataset: Path, cfg: TrainConfig, run: Path, force: bool = False, bf16: str | None = None
) -> tuple[TrainingRun, Trajectories]:
    """Create the run directory for a fresh run (refusing to overwrite one without force).
    Every check runs first: a refused run leaves nothing on disk. `bf16`: TrainingRun's."""
    import shutil

    data = load(dataset)
    if (cfg.model.obs_dim, cfg.model.act_dim) != (data.env.obs_dim, data.env.act_dim):
        raise UserError("config dims do not fit the dataset's env")
    pick_device(cfg.device)
    run = Path(run)
    if run.exists() and not run.is_dir():
        raise UserError(f"{run} exists and is not a directory")
    if run.exists() and any(run.iterdir()):
        if (run / RUN_JSON).exists() and not force:
            raise UserError(
                f"{run} already holds a run: pass --resume {run} to continue it "
                "or --force to start over"
            )
        check_out_path(run, force)
    n_params = count_parameters(build_model(cfg.model))
    meta = new_run_meta(cfg, dataset, data, n_params)
    tr = TrainingRun(run, cfg, data, meta, bf16)
    meta["precision"], meta["machine"] = precision_name(tr.bf16), machine()
    _record_kernels(meta, tr, bf16)
    meta["reads_history"] = reads_history(tr.model)  # labels drop K for a model that says no
    if run.exists():
        shutil.rmtree(run)
    try:
        run.mkdir(parents=True)
    except OSError as e:
        raise UserError(f"cannot create run directory {run}: {e.strerror or e}") from None
    write_json(run / RUN_JSON, meta)
    return tr, data


def _record_kernels(meta: dict[str, Any], tr: TrainingRun, bf16: str | None) -> None:
    """run.json's `bf16_kernels` (native or emulated: dtbench.device.bf16_kernels) and the
    `bf16_override` a study's --bf16 gave, where there is one."""
    kernels = kernels_name(tr.device, tr.bf16)
    for key, value in (("bf16_kernels", kernels), ("bf16_override", bf16)):
        if value:
            meta[key] = value
        else:
            meta.pop(key, None)


# what a resume may change: the rest would make it another run
RESUME_CHANGES = ("steps", "device", "threads")


def resume_run(
    run: Path,
    dataset: Path | None = None,
    changes: dict[str, Any] | None = None,
    bf16: str | None = None,
) -> tuple[TrainingRun, Trajectories] | None:
    """Reopen a run directory at its checkpoint; the dataset must be the same file content.
    `bf16`: TrainingRun's.

    `changes` may raise `steps` (to extend the run) and set `device` and `threads`; any
    other key is refused. A finished run that is not extended is left untouched: None.
    """
    from dataclasses import replace

    run = Path(run)
    meta = read_run(run)
    cfg = run_config(meta)
    changes = dict(changes or {})
    bad = sorted(set(changes) - set(RESUME_CHANGES))
    if bad:
        raise UserError(
            f"--resume continues {run} as it was configured: {', '.join(bad)} cannot change "
            f"(that would be another run); a resume may set {', '.join(RESUME_CHANGES)}"
        )
    path = Path(dataset) if dataset else Path(meta["dataset"]["path"])
    data = None
    if dataset is not None:  # a dataset named for the resume is checked even if nothing is left
        data = load(path)
        if not same_dataset(meta["dataset"]["fingerprint"], path, data):
            raise UserError(f"{path} is not the dataset {run} was trained on (fingerprint differs)")
    new_steps = changes.get("steps", cfg.steps)
    if meta.get("status") == "finished" and new_steps <= int(meta.get("steps_done", cfg.steps)):
        return None
    at = int(read_checkpoint(run / CHECKPOINT)["step"]) if (run / CHECKPOINT).is_file() else 0
    if new_steps < at:
        raise UserError(f"--steps {new_steps} is below the {at} steps {run} has done")
    try:
        cfg = replace(cfg, **changes)
    except (TypeError, ValueError) as e:
        raise UserError(f"bad training config: {e}") from None
    pick_device(cfg.device)
    if data is None:  # the run's own dataset path: checked now, once
        data = load(path)
        if not same_dataset(meta["dataset"]["fingerprint"], path, data):
            raise UserError(f"{path} is not the dataset {run} was trained on (fingerprint differs)")
    tr = TrainingRun(run, cfg, data, meta, bf16)
    if at:
        tr.load_checkpoint()
    else:  # killed before its first checkpoint: start again from step 0
        tr._trim_metrics()
    here, before = precision_name(tr.bf16), precisions(meta)
    kernels = kernels_name(tr.device, tr.bf16)
    # a bf16 run made before run.json recorded its kernels ran on native ones
    was = bf16_kernels_of(meta)[-1] or (
        "native" if before and before[-1] == precision_name(True) else None
    )
    if at and before and (before[-1] != here or (kernels and was and kernels != was)):
        # bf16 "auto" on another kind of machine, or bf16 now on emulated kernels
        change = {"at_step": tr.step, "precision": here, "machine": machine()}
        meta.setdefault("precision_changes", []).append(
            {**change, **({"bf16_kernels": kernels} if kernels else {})}
        )
    elif not at:
        _record_kernels(meta, tr, bf16)
    if changes:
        meta["config"] = cfg.to_dict()
        meta.setdefault("changed_on_resume", []).append({"at": utc_now(), **changes})
    meta["status"] = "running"
    meta.setdefault("resumed_at", []).append(utc_now())
    write_json(run / RUN_JSON, meta)
    return tr, data
