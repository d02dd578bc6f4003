"""Predictor latency (eval forward, CTN vs full Pioformer) and training-step time and throughput
(windows/s, agents/s), as JSON. The training batch is synthetic scenes of TRAIN_SCENE_AGENTS agents,
or with a dataset folder, windows spread over its training split."""
from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import time

import numpy as np

from cli_values import int_at_least
from predictor.errors import PredictorInputError

#: Agents per scene of the training-step batch (about as many as HiVT's published training timings use).
TRAIN_SCENE_AGENTS = 20
WARMUP = 3


def _timed_interleaved(fns: dict, repeats: int, warmup: int = WARMUP) -> dict[str, dict[str, float]]:
    """Time several functions alternately in one loop, so that load changes hit all alike
    and their ratio is measured side by side; median / p90 / min ms each."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1000.0)
    return {k: {"median": round(statistics.median(v), 2), "p90": round(float(np.percentile(v, 90)), 2),
                "min": round(min(v), 2)} for k, v in times.items()}


def training_windows(data: str | None, count: int, seed: int = 1000) -> tuple[list[dict], str]:
    """(`count` training samples, what they are): windows spread over the train split of `data`,
    or synthetic scenes of TRAIN_SCENE_AGENTS agents when `data` is None."""
    from predictor.data import load_split, spread_subset
    from predictor.synthetic import synthetic_scene

    if data is None:
        return ([synthetic_scene(TRAIN_SCENE_AGENTS, seed=seed + i) for i in range(count)],
                f"synthetic scenes of {TRAIN_SCENE_AGENTS} agents")
    return spread_subset(load_split(data, "train"), count), f"windows spread over the train split of {data}"


def bench(agents: list[int], repeats: int, threads: int, train_batch: int, train_repeats: int, dim: int,
          compiled: bool = False, data: str | None = None) -> dict:
    import torch  # heavy imports here: `pioformer bench --help` imports this module

    from predictor.config import LossConfig, ModelConfig
    from predictor.data import collate, scene_tensors
    from predictor.inference import PioformerPredictor, compile_for_inference
    from predictor.losses import pioformer_loss
    from predictor.pioformer import Pioformer
    from predictor.sample import history_only
    from predictor.synthetic import synthetic_scene

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = Pioformer(ModelConfig(embed_dim=dim)).eval()
    out: dict = {"threads": threads, "dim": dim, "torch": torch.__version__, "machine": platform.processor() or platform.machine(),
                 "repeats": repeats, "scenes": "predictor/synthetic.py straight 4-lane road, 15 m per agent per lane",
                 "inference": {}}
    fast = None
    if compiled:  # the same weights, compiled (predictor/inference.py compile_for_inference)
        fast = compile_for_inference(copy.deepcopy(model))
        out["compile_s_first_call"] = {}
    for n in agents:
        scene = synthetic_scene(n, seed=n)
        batch = collate([scene_tensors(scene, model.cfg.local_radius)])
        predictor = PioformerPredictor(model=model, stage=3)
        closed = history_only(scene)
        fns = {"ctn": lambda: model(batch, stage=1, need_aux=False),
               "full": lambda: model(batch, stage=3, need_aux=False),
               "predict": lambda: predictor.predict(closed)}
        with torch.inference_mode():
            if fast is not None:
                t0 = time.perf_counter()
                fast(batch, stage=3, need_aux=False)  # compiles for the first size, specialises for others
                out["compile_s_first_call"][str(n)] = round(time.perf_counter() - t0, 1)
                fns["ctn_compiled"] = lambda: fast(batch, stage=1, need_aux=False)
                fns["full_compiled"] = lambda: fast(batch, stage=3, need_aux=False)
            t = _timed_interleaved(fns, repeats)
        ctn, full, predict = t["ctn"], t["full"], t["predict"]
        row = {
            "ctn_ms": ctn, "full_ms": full, "full_over_ctn": round(full["median"] / ctn["median"], 3),
            "predict_call_ms": predict,
            "edges": {"agent_agent": int(batch.aa_src.numel()), "agent_lane": int(batch.al_lane.numel()),
                      "global": int(batch.gi_src.numel())},
        }
        if fast is not None:
            row.update({"ctn_compiled_ms": t["ctn_compiled"], "full_compiled_ms": t["full_compiled"],
                        "full_compiled_over_full": round(t["full_compiled"]["median"] / full["median"], 3)})
        out["inference"][str(n)] = row
    windows, source = training_windows(data, train_batch)
    batch = collate([scene_tensors(w, model.cfg.local_radius) for w in windows])
    train = {}
    for label, stage in (("ctn", 1), ("full", 3)):
        model.train()
        opt = torch.optim.AdamW(model.parameters(), lr=5e-4)

        def step() -> None:
            loss, _ = pioformer_loss(model(batch, stage=stage, need_aux=True), batch.y, batch.y_valid, LossConfig())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        t = _timed_interleaved({"step": step}, train_repeats, warmup=1)["step"]
        seconds = t["median"] / 1000
        train[label] = {"median_s": round(seconds, 3), "p90_s": round(t["p90"] / 1000, 3),
                        "windows_per_s": round(batch.num_scenes / seconds, 2),
                        "agents_per_s": round(batch.num_agents / seconds, 1)}
    out["train_step"] = {"batch": source, "batch_windows": batch.num_scenes, "batch_agents": batch.num_agents,
                         "supervised_agents": int(batch.y_valid.any(1).sum()), **train}
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", default="16,64,128", help="comma-separated scene sizes")
    parser.add_argument("--repeats", type=int_at_least(1), default=20)
    parser.add_argument("--threads", type=int_at_least(1), default=2)
    parser.add_argument("--train-batch", type=int_at_least(1), default=32)
    parser.add_argument("--train-repeats", type=int_at_least(1), default=5)
    parser.add_argument("--dim", type=int_at_least(1), default=64)
    parser.add_argument("--compile", action="store_true",
                        help="also time the model compiled with torch.compile (predictor.inference.compile_for_inference; "
                             "the first call of each size compiles, tens of seconds)")
    parser.add_argument("--data", default=None, metavar="DIR",
                        help="time the training step on --train-batch windows of this dataset's train split "
                             f"(default: synthetic scenes of {TRAIN_SCENE_AGENTS} agents)")
    parser.add_argument("--json", default=None, help="also write the JSON here")


def main(args: argparse.Namespace) -> int:
    try:
        agents = [int(a) for a in args.agents.split(",") if a]
    except ValueError:
        raise PredictorInputError(f"--agents must be comma-separated integers, got {args.agents!r}") from None
    if not agents or min(agents) < 1:
        raise PredictorInputError("--agents needs at least one positive scene size")
    result = bench(agents, args.repeats, args.threads, args.train_batch, args.train_repeats, args.dim,
                   compiled=args.compile, data=args.data)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        from predictor.evaluate import write_json_atomic

        write_json_atomic(args.json, result)
    return 0
