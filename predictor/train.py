"""`pioformer train`: the three-stage training scheme (paper Sec. 4.5) or end-to-end training.

Run layout (RUN = --out):
  RUN/run.json                 arguments and model config of the run
  RUN/stage<s>/last.pt         resume state after every epoch (and every --checkpoint-every steps)
  RUN/stage<s>/previous.pt     the resume state before it (kept: a damaged last.pt is refused, and
                               --resume continues from this one)
  RUN/stage<s>/best.pt         weights with the best validation minFDE6 of that stage
  RUN/stage<s>/history.jsonl   one line per epoch: losses, val metrics, wall time
  RUN/stage<s>/done.json       written when the stage has finished
  RUN/final.json               which checkpoint is the run's result
Stage 2 starts from stage 1's best weights and copies the auxiliary decoder into the main
decoder; stage 3 starts from stage 2's best. `--resume` continues a killed run where its
last checkpoint left it (the shuffling of each epoch is a function of seed, stage and
epoch, so a resumed epoch sees the same batches; the weights, optimiser, schedule, torch RNG and the
epoch's loss sums come back from the resume state, so a run killed at any point, even by SIGKILL,
and resumed ends with the same checkpoints as one never stopped: equal weights, optimiser state
and metrics, only the wall times differ). CPU by default, CUDA when present;
multi-process with `torchrun --nproc_per_node G -m sim.cli train ...` (DistributedDataParallel,
gloo on CPU, NCCL on GPUs): --batch-size is the global batch, each process takes every G-th
sample of it, and each loss term is normalised over the global batch, so G processes take the
same steps as one process would (tests/predictor/test_training_controls.py).
`--variant no-prn --stage 3 --stage2-from CKPT` is the no-PRN control: stage 3's schedule and
batches on the stage-2 losses, every part but the PRN trained, from the same stage-2 weights;
`--variant no-prn-offsets --stage 3 --stage2-from CKPT` trains stage 3's own losses with the
PRN's offsets held at zero. `--cls-target` / `--cls-temperature` choose the classification
losses' target (predictor/losses.py); every checkpoint records the loss config it was trained with.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from atomic_io import write_text_atomic
from predictor.checkpoint import (CheckpointError, check_config, load_weights, read_checkpoint, read_newest_good,
                                  save_checkpoint, save_keeping_previous, sha256_of)
from cli_values import float_in, int_at_least, positive_float
from predictor.config import (CLS_TARGETS, NON_CTN_FIELDS, NON_TPN_FIELDS, SAMPLERS, SELECT_METRICS, TRAJECTORY_PARAMS,
                              VARIANTS, LossConfig, ModelConfig, TrainConfig)
from predictor.crops import CropSamples
from predictor.data import SampleDataset, collate, load_split, spread_subset
from predictor.scored_agents import ScoredAgents, scored_agents, spread_agents
from predictor.errors import PredictorInputError
from predictor.losses import pioformer_loss
from predictor.metrics import per_agent_metrics, summarise
from predictor.pioformer import CTN_PARTS, TPN_PARTS, Pioformer

#: Stage label of end-to-end training (all parts at once from scratch, paper Table 4).
END_TO_END = "e2e"
STATE_FILE, BEST_FILE, DONE_FILE, HISTORY_FILE = "last.pt", "best.pt", "done.json", "history.jsonl"
#: The resume state last.pt replaced (predictor.checkpoint.save_keeping_previous).
PREVIOUS_FILE = "previous.pt"
#: What a resume state holds beyond a checkpoint's weights (StageTrainer.save_progress).
RESUME_FIELDS = ("optimizer", "scheduler", "epoch", "step_in_epoch", "step", "best", "wall_s", "rng")


def param_groups(model: nn.Module, parts: Sequence[str], weight_decay: float) -> list[dict[str, Any]]:
    """AdamW groups: weight decay on Linear / GRU / attention weight matrices only (HiVT), not on
    biases, norms, embeddings or raw parameters (tokens, attribute tables)."""
    decay, no_decay = [], []
    seen: set[int] = set()
    for part in parts:
        for module in getattr(model, part).modules():
            for name, p in module.named_parameters(recurse=False):
                if id(p) in seen:
                    continue
                seen.add(id(p))
                is_matrix = isinstance(module, (nn.Linear, nn.GRU, nn.MultiheadAttention)) and "weight" in name
                (decay if is_matrix else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


class Distributed:
    """torchrun / DistributedDataParallel set-up, a no-op for a single process."""

    def __init__(self, device_arg: str) -> None:
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if device_arg == "auto":
            device_arg = "cuda" if torch.cuda.is_available() else "cpu"
        if device_arg == "cuda":
            if not torch.cuda.is_available():
                raise PredictorInputError("--device cuda but no CUDA device is available; use --device cpu")
            torch.cuda.set_device(local)
            self.device = torch.device("cuda", local)
        else:
            self.device = torch.device(device_arg)
        if self.world > 1:
            import torch.distributed as dist

            dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def wrap(self, model: nn.Module) -> nn.Module:
        if self.world == 1:
            return model
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)

    def barrier(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def sum_over_processes(self, values: torch.Tensor) -> torch.Tensor:
        """The element-wise sum of `values` over every process (the tensor itself for one process)."""
        if self.world == 1:
            return values
        import torch.distributed as dist

        total = values.detach().clone()
        dist.all_reduce(total)
        return total

    def any_process(self, flag: bool) -> bool:
        """Whether `flag` is set on any process (a barrier: every process calls it)."""
        if self.world == 1:
            return flag
        return bool(self.sum_over_processes(torch.tensor([float(flag)], device=self.device)).item() > 0)


def epoch_size(n: int, epoch_samples: int) -> int:
    """Samples per epoch: `epoch_samples` when 0 < it < n, else the whole training set n."""
    return epoch_samples if 0 < epoch_samples < n else n


def epoch_order(n: int, seed: int, stage: int | str, epoch: int, epoch_samples: int = 0) -> list[int]:
    """The sample order of one epoch: a function of (seed, stage, epoch) only.

    With `epoch_samples` M (0 < M < n) an epoch is the next M samples of a seeded
    permutation of the whole training set, so consecutive short epochs still cover all the
    data before any sample repeats.
    """
    stage_code = 0 if stage == END_TO_END else int(stage)
    per_epoch = epoch_size(n, epoch_samples)
    chunks = max(1, n // per_epoch)
    cycle, chunk = divmod(int(epoch), chunks)
    g = torch.Generator().manual_seed((int(seed) * 1_000_003 + stage_code * 10_007 + cycle) % (2 ** 63))
    return torch.randperm(n, generator=g)[chunk * per_epoch:(chunk + 1) * per_epoch].tolist()


def epoch_batches(n: int, seed: int, stage: int | str, epoch: int, epoch_samples: int, batch_size: int,
                  world: int = 1) -> list[list[int]]:
    """The global batches of one epoch (each process takes every world-th sample of each, so
    the batch is `batch_size` in total whatever the number of processes). A last batch with
    fewer samples than processes is dropped: every process must have a sample to step with."""
    order = epoch_order(n, seed, stage, epoch, epoch_samples)
    batches = [order[i:i + batch_size] for i in range(0, len(order), batch_size)]
    return [b for b in batches if len(b) >= world]


def validate(model: Pioformer, agents: ScoredAgents, stage: int, device: torch.device, batch_size: int) -> dict[str, Any]:
    """Validation metrics of the stage's final output for the scored agents (labelled, complete futures)."""
    from predictor.evaluate import model_agent_outputs

    if not len(agents):
        return {"count": 0}
    traj, probs, gt = model_agent_outputs(model, agents, stage=stage, batch_size=batch_size, device=str(device))
    return summarise(per_agent_metrics(traj, probs, gt, np.ones(gt.shape[:2], bool)), traj.shape[1])


def _stage_list(model: Pioformer, stage_arg: str, end_to_end: bool) -> list[int | str]:
    if end_to_end:
        return [END_TO_END]
    available = [1] + ([2] if model.cfg.use_tpn else []) + ([3] if model.cfg.use_prn else [])
    if stage_arg == "all":
        return available
    s = int(stage_arg)
    if s == 3 and model.cfg.use_tpn and not model.cfg.use_prn:
        return [3]  # the no-PRN control: stage 3's schedule on the stage-2 losses, from stage 2's best
    if s not in available:
        raise PredictorInputError(f"--stage {s} does not exist for --variant {model.cfg.variant} (stages {available})")
    return [s]


#: What an adopted stage-s checkpoint provides: its parts, and the config fields it does not depend on.
ADOPTABLE_STAGES = {1: (CTN_PARTS, NON_CTN_FIELDS), 2: (CTN_PARTS + TPN_PARTS, NON_TPN_FIELDS)}


def stage_seed(seed: int, stage: int | str) -> int:
    """The torch seed a stage's model is built under (a function of the training seed and the stage)."""
    return int(seed) * 1000 + (0 if stage == END_TO_END else int(stage))


def adopt_stage(run: Path, cfg: ModelConfig, source: str | os.PathLike, stage: int, seed: int = 0) -> Path:
    """Write RUN/stage<stage>/best.pt from the weights of another run's checkpoint: the CTN for
    stage 1, the CTN and TPN for stage 2 (any variant that agrees on the config fields those
    parts depend on); the later parts of `source`, if any, are not taken. The parts not taken
    start as a stage-1 trainer builds them under `seed` (stage_seed; a stage passes the parts it
    does not train on unchanged), so an adopted stage 2 of the same variant and seed equals the
    source run's own stage-2 checkpoint."""
    parts, free_fields = ADOPTABLE_STAGES[stage]
    source = Path(source)
    data = read_checkpoint(source)
    src_cfg = ModelConfig.from_dict(data["model_config"])
    check_config(source, src_cfg.with_(**{f: getattr(cfg, f) for f in free_fields}), cfg)
    torch.manual_seed(stage_seed(seed, 1))
    model = Pioformer(cfg)
    keys = [k for k in model.state_dict() if k.split(".", 1)[0] in parts]
    missing = [k for k in keys if k not in data["state_dict"]]
    if missing:
        raise CheckpointError(f"--stage{stage}-from {source} lacks {len(missing)} weights of {', '.join(parts)} "
                              f"(e.g. {missing[0]}); is it a stage-{stage} checkpoint or later?")
    model.load_state_dict({k: data["state_dict"][k] for k in keys}, strict=False)
    sdir = run / f"stage{stage}"
    sdir.mkdir(parents=True, exist_ok=True)
    best = save_checkpoint(sdir / BEST_FILE, model, stage, metrics=data.get("metrics", {}))
    write_text_atomic(sdir / DONE_FILE, json.dumps({"stage": stage, "adopted_from": str(source), "sha256": sha256_of(source)}))
    return best


def _previous(stages_available: list[int], stage: int) -> int | None:
    before = [s for s in stages_available if s < stage]
    return before[-1] if before else None


@dataclass
class StageProgress:
    """Where a stage's training stands; saved in last.pt after every epoch, so --resume continues it."""

    epoch: int = 0  #: epochs finished
    step_in_epoch: int = 0  #: batches of epoch `epoch` already done (a mid-epoch checkpoint)
    step: int = 0  #: optimisation steps so far
    best: float = math.inf  #: best validation `select_metric` so far
    stale_evaluations: int = 0  #: validations since `best` last improved
    wall_s: float = 0.0  #: training wall time so far (batches only)
    loss_sums: dict[str, float] = field(default_factory=dict)  #: summed loss parts of epoch `epoch`'s batches so far


class StageTrainer:
    """One stage's model, optimiser and schedule (paper Sec. 4.5), and its checkpoints in RUN/stage<s>/."""

    def __init__(self, run: Path, stage: int | str, cfg: ModelConfig, tcfg: TrainConfig, n_train: int,
                 dist: Distributed) -> None:
        self.stage, self.tcfg, self.dist = stage, tcfg, dist
        self.sdir = run / f"stage{stage}"
        self.best_path, self.state_path = self.sdir / BEST_FILE, self.sdir / STATE_FILE
        self.previous_path = self.sdir / PREVIOUS_FILE
        torch.manual_seed(stage_seed(tcfg.seed, stage))
        self.model = Pioformer(cfg)
        # A variant without the PRN trains its third stage on the stage-2 losses (the no-PRN control).
        self.forward_stage = self.model.max_stage if stage == END_TO_END else min(int(stage), self.model.max_stage)
        self._load_previous_stage(run, cfg)
        self.model.to(dist.device)
        parts = self.model.stage_parts(self.forward_stage)
        self.optimizer = torch.optim.AdamW(param_groups(self.model, parts, tcfg.weight_decay), lr=tcfg.lr)
        steps_per_epoch = max(1, len(epoch_batches(n_train, tcfg.seed, stage, 0, tcfg.epoch_samples, tcfg.batch_size,
                                                   dist.world)))
        total_steps = tcfg.epochs * steps_per_epoch
        if tcfg.max_steps:
            total_steps = min(total_steps, tcfg.max_steps)
        self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, T_max=max(1, total_steps))
        #: Set when a `pause_at_step` ended the run with its resume state saved, the stage unfinished.
        self.paused = False

    def _load_previous_stage(self, run: Path, cfg: ModelConfig) -> None:
        """Start from the previous stage's best weights (Sec. 4.5); stage 2 also copies the
        auxiliary decoder into the main one."""
        if self.stage == END_TO_END:
            return
        stages_available = [1] + ([2] if cfg.use_tpn else []) + ([3] if cfg.use_prn else [])
        prev = _previous(stages_available, int(self.stage))
        if prev is None:
            return
        prev_path = run / f"stage{prev}" / BEST_FILE
        if not prev_path.exists():
            raise FileNotFoundError(f"stage {self.stage} needs {prev_path}; train stage {prev} first (or --stage all)")
        load_weights(self.model, read_checkpoint(prev_path)["state_dict"], prev_path)
        if int(self.stage) == 2:
            self.model.init_tpn_as_ctn()

    def resume(self) -> StageProgress:
        """The progress of the newest good resume state, last.pt or previous.pt (weights, optimiser,
        schedule, RNG and the epoch's loss sums restored), or a fresh start when there is none. A
        corrupted or truncated one is refused with a warning and moved aside (read_newest_good)."""
        found = read_newest_good([self.state_path, self.previous_path], RESUME_FIELDS, "step")
        if found is None:
            return StageProgress()
        path, st = found
        load_weights(self.model, st["state_dict"], path)
        self.optimizer.load_state_dict(st["optimizer"])
        self.scheduler.load_state_dict(st["scheduler"])
        progress = StageProgress(int(st["epoch"]), int(st["step_in_epoch"]), int(st["step"]), float(st["best"]),
                                 int(st.get("stale_evaluations", 0)), float(st["wall_s"]), dict(st.get("loss_sums", {})))
        torch.set_rng_state(st["rng"])
        if self.dist.main:
            print(f"stage {self.stage}: resuming at epoch {progress.epoch + 1}, step {progress.step} from {path}",
                  file=sys.stderr)
        return progress

    def save_progress(self, progress: StageProgress) -> None:
        """last.pt: everything --resume needs to continue from `progress` (main process only)."""
        if not self.dist.main:
            return
        save_keeping_previous(self.state_path, self.previous_path, self.model, self.forward_stage,
                              loss_config=self.tcfg.loss, extra={
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "epoch": progress.epoch, "step_in_epoch": progress.step_in_epoch, "step": progress.step,
            "best": progress.best, "stale_evaluations": progress.stale_evaluations, "wall_s": progress.wall_s,
            "rng": torch.get_rng_state(),
            "loss_sums": dict(progress.loss_sums),
        })

    def train_epoch(self, net: nn.Module, dataset: SampleDataset, epoch: int, first: int, progress: StageProgress,
                    show_progress: bool, pause_at_step: int = 0) -> tuple[dict[str, float], int, bool]:
        """Batches `first`.. of `epoch`: (summed loss parts, batches run, whether max_steps was reached).
        At `pause_at_step` steps (0: never) the resume state is saved and `self.paused` set instead."""
        tcfg, dist = self.tcfg, self.dist
        batches = epoch_batches(len(dataset), tcfg.seed, self.stage, epoch, tcfg.epoch_samples, tcfg.batch_size,
                                dist.world)
        reduce_counts = dist.sum_over_processes if dist.world > 1 else None
        bar = None
        if show_progress and dist.main:
            from tqdm import tqdm

            bar = tqdm(total=len(batches), initial=first, desc=f"stage {self.stage} epoch {epoch + 1}/{tcfg.epochs}",
                       unit="batch", dynamic_ncols=True, file=sys.stderr, mininterval=1.0 if sys.stderr.isatty() else 30.0)
        net.train()
        # Resumed mid-epoch: the loss sums of the epoch's first batches come from the resume state.
        sums: dict[str, float] = dict(progress.loss_sums) if first else {}
        count = first if sums else 0
        stop = False
        for b_idx in range(first, len(batches)):
            if tcfg.max_steps and progress.step >= tcfg.max_steps:  # resumed from the step that reached it
                stop = True
                break
            if pause_at_step and progress.step >= pause_at_step:
                progress.epoch, progress.step_in_epoch, progress.loss_sums = epoch, b_idx, dict(sums)
                self.save_progress(progress)
                self.paused = True
                break
            t0 = time.perf_counter()
            batch = collate([dataset[i] for i in batches[b_idx][dist.rank::dist.world]]).to(dist.device)
            out = net(batch, stage=self.forward_stage, need_aux=True)
            # This process's share of the loss over the global batch (the shares sum to it).
            loss, parts_log = pioformer_loss(out, batch.y, batch.y_valid, tcfg.loss, reduce_counts=reduce_counts)
            if not torch.isfinite(loss):
                raise ValueError(f"stage {self.stage}: loss became {float(loss)} at step {progress.step}; "
                                 "lower --lr or check the data")
            self.optimizer.zero_grad(set_to_none=True)
            # DDP averages the gradients over the processes: scaled by the world size, the average
            # is the gradient of the summed shares, i.e. of the global batch's loss.
            (loss * dist.world).backward()
            self.optimizer.step()
            self.scheduler.step()
            progress.step += 1
            count += 1
            logged = {"loss": float(loss.detach()), **parts_log}
            if dist.world > 1:
                totals = dist.sum_over_processes(torch.tensor(list(logged.values()), dtype=torch.float64))
                logged = dict(zip(logged, totals.tolist()))
            for k, v in logged.items():
                sums[k] = sums.get(k, 0.0) + v
            dt = time.perf_counter() - t0
            progress.wall_s += dt
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{sums['loss'] / count:.3f}", samples_s=f"{len(batches[b_idx]) / dt:.1f}",
                                refresh=False)
            if tcfg.checkpoint_every_steps and progress.step % tcfg.checkpoint_every_steps == 0:
                progress.epoch, progress.step_in_epoch, progress.loss_sums = epoch, b_idx + 1, dict(sums)
                self.save_progress(progress)
            if tcfg.max_steps and progress.step >= tcfg.max_steps:
                stop = True
                break
        if bar is not None:
            bar.close()
        return sums, count, stop

    def end_epoch(self, epoch: int, val_agents: ScoredAgents, sums: dict[str, float], count: int,
                  progress: StageProgress, epoch_s: float) -> bool:
        """Validate, keep best.pt, append the epoch to history.jsonl and save last.pt (main process).
        Returns whether the stage stops early (TrainConfig.patience)."""
        tcfg = self.tcfg
        val = validate(self.model, val_agents, self.forward_stage, self.dist.device, tcfg.batch_size)
        fde, score = val.get("minFDE6"), val.get(tcfg.select_metric)
        progress.stale_evaluations += 1
        if score is not None and score < progress.best:
            progress.best, progress.stale_evaluations = float(score), 0
            save_checkpoint(self.best_path, self.model, self.forward_stage, loss_config=self.tcfg.loss,
                            metrics={k: v for k, v in val.items() if v is not None},
                            extra={"epoch": epoch + 1, "step": progress.step})
        elif not self.best_path.exists():
            save_checkpoint(self.best_path, self.model, self.forward_stage, loss_config=self.tcfg.loss,
                            extra={"epoch": epoch + 1, "step": progress.step})
        stop = bool(tcfg.patience and progress.step >= tcfg.min_steps and progress.stale_evaluations >= tcfg.patience)
        record = {"stage": self.stage, "epoch": epoch + 1, "step": progress.step,
                  "train": {k: v / max(count, 1) for k, v in sums.items()}, "val": val,
                  f"best_{tcfg.select_metric}": progress.best, "stale_evaluations": progress.stale_evaluations,
                  "stopped_early": stop, "epoch_s": round(epoch_s, 1), "lr": self.scheduler.get_last_lr()[0]}
        _append_line(self.sdir / HISTORY_FILE, json.dumps(record))
        print(f"stage {self.stage} epoch {epoch + 1}: loss {record['train'].get('loss', float('nan')):.4f}  "
              f"val minFDE6 {fde if fde is None else round(fde, 4)}  best {tcfg.select_metric} {progress.best:.4f}  "
              f"({record['epoch_s']} s){'  stopping: no improvement for ' + str(tcfg.patience) + ' validations' if stop else ''}",
              file=sys.stderr)
        progress.epoch, progress.step_in_epoch, progress.loss_sums = epoch + 1, 0, {}
        self.save_progress(progress)
        return stop

    def finish(self, progress: StageProgress) -> None:
        """done.json: the stage has finished (main process)."""
        write_text_atomic(self.sdir / DONE_FILE, json.dumps(
            {"stage": self.stage, "steps": progress.step, f"best_{self.tcfg.select_metric}": progress.best,
             "train_wall_s": round(progress.wall_s, 1)}))


def _append_line(path: Path, line: str) -> None:
    """Append one line to a small log file, rewriting it atomically (atomic_io)."""
    old = path.read_text() if path.exists() else ""
    write_text_atomic(path, old + line + "\n")


def _drop_history_after(path: Path, epochs: int) -> None:
    """Remove the history lines of epochs after the first `epochs` (a resumed run trains those again:
    it was killed after writing their lines, before its resume state had them)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines()
    kept = [line for line in lines if json.loads(line).get("epoch", 0) <= epochs]
    if len(kept) < len(lines):
        write_text_atomic(path, "".join(line + "\n" for line in kept))


def train_stage(run: Path, stage: int | str, cfg: ModelConfig, tcfg: TrainConfig, train_samples: Sequence[dict],
                val_agents: ScoredAgents, dist: Distributed, resume: bool, progress: bool,
                pause_at_step: int = 0) -> Path | None:
    """Train one stage (or continue it with `resume`); returns the path of its best checkpoint, or
    None when `pause_at_step` (> 0) paused it: its resume state saved, `--resume` continues exactly."""
    sdir = run / f"stage{stage}"
    if resume and (sdir / DONE_FILE).exists() and (sdir / BEST_FILE).exists():
        if dist.main:
            print(f"stage {stage}: already done, skipping ({sdir / BEST_FILE})", file=sys.stderr)
        return sdir / BEST_FILE
    sdir.mkdir(parents=True, exist_ok=True)
    trainer = StageTrainer(run, stage, cfg, tcfg, len(train_samples), dist)
    state = trainer.resume() if resume else StageProgress()
    if resume and dist.main:
        _drop_history_after(sdir / HISTORY_FILE, state.epoch)
    net = dist.wrap(trainer.model)
    dataset = SampleDataset(train_samples, cfg.local_radius)
    start_epoch, skip = state.epoch, state.step_in_epoch
    for epoch in range(start_epoch, tcfg.epochs):
        if tcfg.max_steps and state.step >= tcfg.max_steps and not (epoch == start_epoch and skip):
            break  # resumed after the epoch that reached --max-steps ended: nothing is left to train
        if tcfg.patience and state.step >= tcfg.min_steps and state.stale_evaluations >= tcfg.patience:
            break  # resumed after the validation that stopped the stage early
        if pause_at_step and state.step >= pause_at_step:  # at an epoch's end: last.pt already holds it
            trainer.paused = True
            break
        t_epoch = time.perf_counter()
        sums, count, stop = trainer.train_epoch(net, dataset, epoch, skip if epoch == start_epoch else 0, state, progress,
                                                pause_at_step)
        if trainer.paused:
            break
        if dist.main:
            stop |= trainer.end_epoch(epoch, val_agents, sums, count, state, time.perf_counter() - t_epoch)
        stop = dist.any_process(stop)
        if stop:
            break
    if trainer.paused:
        if dist.main:
            print(f"stage {stage}: paused at step {state.step}; the same command with --resume continues it",
                  file=sys.stderr)
        return None
    if dist.main:
        trainer.finish(state)
    dist.barrier()
    return trainer.best_path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    t, m = TrainConfig(), ModelConfig()
    parser.add_argument("--data", required=True, help="dataset folder (manifest.json + shards)")
    parser.add_argument("--stage", default="all", choices=("1", "2", "3", "all"), help="stage to train (default all: 1, 2, 3 in sequence)")
    parser.add_argument("--epochs", type=int_at_least(1), default=t.epochs, help=f"epochs per stage (default {t.epochs})")
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--resume", action="store_true", help="continue a killed run from its checkpoints")
    parser.add_argument("--dim", type=int_at_least(1), default=64, help="embedding dim: 64 (Pioformer) or 128 (Pioformer-L)")
    parser.add_argument("--variant", default="pioformer", choices=VARIANTS, help="model variant / ablation")
    parser.add_argument("--end-to-end", action="store_true", help="train every part at once from scratch (paper Table 4)")
    parser.add_argument("--stage1-from", default=None, metavar="CKPT",
                        help="take stage 1 (the CTN) from this checkpoint instead of training it, so ablations "
                             "share one CTN and differ only in what they ablate")
    parser.add_argument("--stage2-from", default=None, metavar="CKPT",
                        help="take stages 1-2 (CTN + TPN) from this checkpoint and train stage 3 only; with "
                             "--variant no-prn --stage 3 this is the no-PRN control of stage 3")
    parser.add_argument("--dropout", type=float_in(0.0, 1.0), default=m.dropout, help=f"dropout rate (default {m.dropout})")
    parser.add_argument("--trajectory-param", default=m.trajectory_param, choices=TRAJECTORY_PARAMS,
                        help="how the decoders' output becomes positions (default %(default)s; 'position' is HiVT's)")
    parser.add_argument("--cls-target", default=t.loss.cls_target, choices=CLS_TARGETS,
                        help="target of the classification losses: soft = softmax(-ADE / --cls-temperature) "
                             "(HiVT's), wta = one-hot of the best mode by FDE, mixture-nll = QCNet's endpoint "
                             "mixture NLL (default %(default)s)")
    parser.add_argument("--cls-temperature", type=positive_float, default=t.loss.cls_temperature, metavar="METRES",
                        help="temperature tau of the soft target, in metres of ADE (default %(default)s)")
    parser.add_argument("--seed", type=int_at_least(0), default=t.seed)
    parser.add_argument("--max-steps", type=int_at_least(0, "0 = no limit"), default=0,
                        help="stop each stage after this many optimisation steps (0: no limit)")
    parser.add_argument("--batch-size", type=int_at_least(1), default=t.batch_size,
                        help="samples per optimisation step, in total over every process (torchrun)")
    parser.add_argument("--lr", type=positive_float, default=t.lr)
    parser.add_argument("--weight-decay", type=float_in(0.0, math.inf), default=t.weight_decay)
    parser.add_argument("--checkpoint-every", type=int_at_least(0, "0 = only at epoch ends"), default=0, help="also save the resume state every M steps")
    parser.add_argument("--val-samples", type=int_at_least(0, "0 = all"), default=0,
                        help="validate on about M scored agents: every agent of windows spread evenly over the "
                             "val split (default all)")
    parser.add_argument("--select-metric", default=t.select_metric, choices=SELECT_METRICS,
                        help="validation metric that picks each stage's best.pt and that --patience watches "
                             "(default %(default)s)")
    parser.add_argument("--patience", type=int_at_least(0, "0 = never stop early"), default=t.patience, metavar="N",
                        help="stop a stage when --select-metric has not improved for N validations (one per "
                             "epoch; set --epoch-samples to validate more often), once --min-steps are done "
                             "(default 0: train every epoch)")
    parser.add_argument("--min-steps", type=int_at_least(0), default=t.min_steps,
                        help="optimisation steps a stage trains before --patience may stop it (default 0)")
    parser.add_argument("--pause-at-step", type=int_at_least(0, "0 = never"), default=0, metavar="N",
                        help="save the resume state and stop once the stage has taken N steps in all (not a change "
                             "of schedule: --resume continues exactly as if never paused); for keeping a long "
                             "stage's progress elsewhere between chunks (default 0: never)")
    parser.add_argument("--sampler", default=t.sampler, choices=SAMPLERS,
                        help="a training sample: windows = a scene window, every agent supervised, each window "
                             "once an epoch; crops = a 50 m crop around each scored agent of a window "
                             "(default %(default)s)")
    parser.add_argument("--train-samples", type=int_at_least(0, "0 = all"), default=0, help="train on M samples spread over the split (default all)")
    parser.add_argument("--epoch-samples", type=int_at_least(0, "0 = all"), default=0,
                        help="samples per epoch (default 0: the whole training set); consecutive epochs walk through it")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--threads", type=int_at_least(0, "0 = torch's choice"), default=0, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--no-progress", action="store_true")


#: What a run.json from before a training field held: the soft target over 1 m, crops.
FIELDS_BEFORE_RECORDED = {"cls_target": "soft", "cls_temperature": 1.0, "sampler": "crops"}


def _check_same_training(run: Path, old: dict, tcfg: TrainConfig) -> None:
    """A resumed run keeps its classification target and its sampler."""
    old_train = old.get("train") or {}
    recorded = {**FIELDS_BEFORE_RECORDED, **(old_train.get("loss") or {}),
                **({"sampler": old_train["sampler"]} if "sampler" in old_train else {})}
    for name in FIELDS_BEFORE_RECORDED:
        now = getattr(tcfg if name == "sampler" else tcfg.loss, name)
        if recorded[name] != now:
            flag = "--" + name.replace("_", "-")
            raise PredictorInputError(f"{run} was trained with {flag} {recorded[name]}, not {now}; "
                                      f"resume it with {flag} {recorded[name]} or use a new --out")


def main(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = ModelConfig(variant=args.variant, embed_dim=args.dim, dropout=args.dropout,
                      trajectory_param=args.trajectory_param)
    tcfg = TrainConfig(lr=args.lr, weight_decay=args.weight_decay, batch_size=args.batch_size, epochs=args.epochs,
                       seed=args.seed, checkpoint_every_steps=args.checkpoint_every, max_steps=args.max_steps,
                       epoch_samples=args.epoch_samples, sampler=args.sampler, select_metric=args.select_metric,
                       patience=args.patience, min_steps=args.min_steps,
                       loss=LossConfig(cls_target=args.cls_target, cls_temperature=args.cls_temperature))
    run = Path(args.out)
    run_file = run / "run.json"
    settings = {"model": cfg.to_dict(), "train": asdict(tcfg), "data": str(args.data), "stage": args.stage,
                "end_to_end": args.end_to_end, "train_samples": args.train_samples, "val_samples": args.val_samples}
    if run_file.exists():
        try:
            old = json.loads(run_file.read_text())
            if not isinstance(old, dict):
                raise ValueError(f"a JSON {type(old).__name__}")
        except (ValueError, UnicodeDecodeError):
            raise PredictorInputError(f"{run_file} is not valid JSON (a damaged run folder); "
                                      "choose another --out or delete it to start again") from None
        if not args.resume:
            raise FileExistsError(f"{run} already holds a run; pass --resume to continue it or choose another --out")
        if old.get("model") != settings["model"]:
            raise PredictorInputError(f"{run} was trained with another model config ({old.get('model')}); use a new --out")
        _check_same_training(run, old, tcfg)
    dist = Distributed(args.device)
    if dist.main:
        run.mkdir(parents=True, exist_ok=True)
        write_text_atomic(run_file, json.dumps(settings, indent=2))
    train_samples = load_split(args.data, "train")
    if tcfg.sampler == "crops":
        train_samples = CropSamples(train_samples)
    val_agents = spread_agents(scored_agents(load_split(args.data, "val")), args.val_samples)
    if args.train_samples:
        train_samples = spread_subset(train_samples, args.train_samples)
    if not train_samples:
        raise PredictorInputError(f"dataset {args.data} has no training samples")
    if dist.main:
        print(f"train {len(train_samples)} {tcfg.sampler}, val {len(val_agents)} scored agents; device {dist.device}; "
              f"variant {cfg.variant}, dim {cfg.embed_dim}", file=sys.stderr)
    stages = _stage_list(Pioformer(cfg), args.stage, args.end_to_end)
    adopted = [(stage, src) for stage, src in ((1, args.stage1_from), (2, args.stage2_from)) if src]
    if len(adopted) > 1:
        raise PredictorInputError("--stage1-from and --stage2-from exclude each other (--stage2-from brings the CTN too)")
    for adopted_stage, source in adopted:
        if args.end_to_end:
            raise PredictorInputError(f"--stage{adopted_stage}-from and --end-to-end exclude each other "
                             "(end-to-end trains everything from scratch)")
        if adopted_stage == 2 and not cfg.use_tpn:
            raise PredictorInputError(f"--stage2-from needs a variant with a TPN; --variant {cfg.variant} has none")
        if dist.main and not (args.resume and (run / f"stage{adopted_stage}" / DONE_FILE).exists()):
            adopt_stage(run, cfg, source, adopted_stage, tcfg.seed)
        dist.barrier()
        stages = [s for s in stages if s != END_TO_END and s > adopted_stage]
        if not stages:
            raise PredictorInputError(f"--stage{adopted_stage}-from leaves nothing to train with --stage {args.stage} "
                             f"--variant {cfg.variant}")
    t0 = time.perf_counter()
    best = None
    for stage in stages:
        best = train_stage(run, stage, cfg, tcfg, train_samples, val_agents, dist, args.resume, not args.no_progress,
                           args.pause_at_step)
        if best is None:  # paused: nothing after it runs, no final.json
            return 0
    if dist.main and best is not None:
        final = {"checkpoint": str(best.relative_to(run)), "stages": [str(s) for s in stages],
                 "metrics": read_checkpoint(best).get("metrics", {}), "wall_s_this_invocation": round(time.perf_counter() - t0, 1)}
        write_text_atomic(run / "final.json", json.dumps(final, indent=2))
        print(f"done: {run / final['checkpoint']}  val {final['metrics']}", file=sys.stderr)
    return 0


def disk_full_advice(args: argparse.Namespace, command_line: str) -> str:
    """What a full disk left safe in the run folder and how to finish (the `pioformer` CLI's one line)."""
    resume = command_line if args.resume else f"{command_line} --resume"
    return (f"The checkpoints in {args.out} are whole: each stage's {STATE_FILE} (or {PREVIOUS_FILE}) holds its "
            f"resume state. Free space, then run `{resume}`: it continues from there")
