"""GIFs of episodes drawn from their logs alone (matplotlib): lanes, every vehicle box,
each predicted vehicle's modes (opacity by probability), and the ego's plan.

The view follows the ego. highway-env's y axis points down on screen; we flip it so
the GIF looks like highway-env's own rendering.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from predictor.atomic_io import write_bytes_atomic
from sim.scene.boxes import box_corners
from sim.loop.episode_log import EpisodeLog


@dataclass(frozen=True)
class RenderConfig:
    #: Half the side of the square view around the ego [m].
    view_half_m: float = 45.0
    #: Draw every n-th step (10 Hz log: 2 -> 5 frames per second of episode).
    every: int = 2
    #: Frame size [inch] and resolution.
    size_in: float = 4.0
    dpi: int = 80
    #: Milliseconds per GIF frame (real time at `every` = 2 is 200).
    frame_ms: int = 200
    #: Minimum opacity of a predicted mode (scaled up with its probability).
    mode_min_alpha: float = 0.15


EGO_COLOUR = "#d62728"
OTHER_COLOUR = "#1f77b4"
CRASHED_COLOUR = "#7f7f7f"
PLAN_COLOUR = "#2ca02c"
LANE_COLOUR = "#bbbbbb"
ROUTE_COLOUR = "#ff7f0e"


def _lane_edges(line: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    d = np.gradient(line, axis=0) if len(line) > 1 else np.array([[1.0, 0.0]])
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    return line + n * width / 2.0, line - n * width / 2.0


def render_frames(log: EpisodeLog, config: RenderConfig = RenderConfig()) -> list[np.ndarray]:
    """RGB frames [H, W, 3] uint8 of the episode, one per `config.every` steps."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.figure import Figure

    ego = log.ego
    state, present, crashed = log["state"], log["present"], log["crashed"]
    size = log["vehicle_size"]
    lanes = log.lanes
    widths = log["lane_width"]
    edges = [seg for lane, w in zip(lanes, widths) if len(lane) > 1 for seg in _lane_edges(lane, float(w))]
    pred_step = log["pred_step"]
    traj_all = log.pred_traj() if pred_step.size else None
    probs_all = log["pred_probs"]
    frames = []
    fig = Figure(figsize=(config.size_in, config.size_in), dpi=config.dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.92))
    meta = log.meta
    for step in range(0, log.num_steps, max(1, config.every)):
        ax.clear()
        ax.set_facecolor("#f4f4f4")
        if edges:
            ax.add_collection(LineCollection(edges, colors=LANE_COLOUR, linewidths=0.8))
        if lanes:
            ax.add_collection(LineCollection([l for l in lanes if len(l) > 1], colors=LANE_COLOUR,
                                             linewidths=0.5, linestyles="dashed"))
        route = log["route_line"]
        if len(route) > 1:
            ax.plot(route[:, 0], route[:, 1], color=ROUTE_COLOUR, lw=0.8, alpha=0.5)
        idx = np.flatnonzero(present[step])
        st = state[step, idx].astype(np.float64)
        polys = box_corners(st[:, :2], st[:, 2], size[idx, 0], size[idx, 1])
        colours = [EGO_COLOUR if j == ego else (CRASHED_COLOUR if crashed[step, j] else OTHER_COLOUR) for j in idx]
        ax.add_collection(PolyCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.5))
        rows = np.flatnonzero(pred_step == step)
        if rows.size and traj_all is not None:
            segs, alphas = [], []
            for r in rows:
                for k in range(traj_all.shape[1]):
                    segs.append(traj_all[r, k])
                    alphas.append(config.mode_min_alpha + (1 - config.mode_min_alpha) * float(probs_all[r, k]))
            rgba = np.zeros((len(segs), 4))
            rgba[:, :3] = (0.58, 0.40, 0.74)
            rgba[:, 3] = np.clip(alphas, 0.0, 1.0)
            ax.add_collection(LineCollection(segs, colors=rgba, linewidths=0.8))
        plan = log["plan_states"][step]
        if np.isfinite(plan[:, :2]).all():
            ax.plot(plan[:, 0], plan[:, 1], color=PLAN_COLOUR, lw=2.0)
        centre = state[step, ego, :2] if present[step, ego] else np.nanmean(st[:, :2], axis=0)
        h = config.view_half_m
        ax.set_xlim(centre[0] - h, centre[0] + h)
        ax.set_ylim(centre[1] + h, centre[1] - h)  # y down, as highway-env draws it
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        speed = float(state[step, ego, 3]) if present[step, ego] else float("nan")
        mode = "policy" if log["policy_active"][step] else "warm-up (IDM)"
        fig.suptitle(
            f"{meta.get('scenario', '?')} | {meta.get('policy', '?')} | seed {meta.get('seed', '?')}\n"
            f"t = {step * log.step_s:4.1f} s  v = {speed:4.1f} m/s  {mode}"
            + ("  CRASHED" if crashed[step, ego] else ""),
            fontsize=7,
        )
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return frames


def write_gif(log: EpisodeLog, path: str | Path, config: RenderConfig = RenderConfig()) -> Path:
    """Render the episode and write it as a looping GIF, atomically."""
    import imageio.v3 as iio

    frames = render_frames(log, config)
    data = iio.imwrite("<bytes>", np.stack(frames), extension=".gif", duration=config.frame_ms, loop=0)
    return write_bytes_atomic(path, data)
