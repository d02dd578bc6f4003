"""GIFs of episodes drawn from their logs alone (matplotlib): lanes, every vehicle box,
each predicted vehicle's modes (shaded by probability), the ego's plan, a legend, and the
ego's first collision marked.

The view follows the ego and is fitted to the road: its aspect follows the road's extent (a
wide strip for a motorway, a square for a junction), and on an axis where the road is
narrower than the view the view is centred on the road instead of the ego, so a straight
road fills the frame rather than crossing an empty square. highway-env's y axis points down
on screen; we flip it so the GIF looks like highway-env's own rendering.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atomic_io import write_atomic
from motion.boxes import box_corners
from sim.loop.episode_log import EpisodeLog


@dataclass(frozen=True)
class RenderConfig:
    #: Width of the view (screen x) [m].
    view_width_m: float = 110.0
    #: Aspect (width / height) bounds of the view; the road's own extent picks within them.
    min_aspect: float = 1.0
    max_aspect: float = 2.5
    #: Margin around the lanes' bounding box [m].
    road_margin_m: float = 6.0
    #: Draw every n-th step (10 Hz log: 3 -> 3.3 frames per second of episode).
    every: int = 3
    #: Frame width [inch] and resolution: 8 in x 80 dpi = 640 px wide.
    width_in: float = 8.0
    dpi: int = 80
    #: Milliseconds per GIF frame (real time at `every` = 3 is 300).
    frame_ms: int = 300
    #: Colours of the GIF's one palette (shared by all frames, no dithering: small files, steady colours).
    gif_colours: int = 128
    #: The collision frame is shown this many frames long.
    collision_hold_frames: int = 8
    #: Opacity of a predicted mode: min_alpha + (1 - min_alpha) x probability; width likewise.
    mode_min_alpha: float = 0.12
    mode_max_width: float = 2.2


EGO_COLOUR = "#d62728"
OTHER_COLOUR = "#1f77b4"
CRASHED_COLOUR = "#7f7f7f"
PLAN_COLOUR = "#2ca02c"
LANE_COLOUR = "#bbbbbb"
ROUTE_COLOUR = "#ff7f0e"
MODE_RGB = (0.58, 0.40, 0.74)
ROAD_FACE = "#e6e6e6"


def _lane_edges(line: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    d = np.gradient(line, axis=0) if len(line) > 1 else np.array([[1.0, 0.0]])
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    return line + n * width / 2.0, line - n * width / 2.0


def view_window(road_lo: np.ndarray, road_hi: np.ndarray, ego_xy: np.ndarray,
                config: RenderConfig = RenderConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(lower corner, upper corner) [2] of the view around the ego, fitted to the road's box."""
    span = np.maximum(road_hi - road_lo, 1.0)
    # Landscape or square on screen: a road longer in y than in x gets a square view.
    aspect = float(np.clip(span[0] / span[1], config.min_aspect, config.max_aspect))
    size = np.array([config.view_width_m, config.view_width_m / aspect])
    centre = np.asarray(ego_xy, np.float64).copy()
    for axis in range(2):
        if size[axis] >= span[axis]:
            centre[axis] = (road_lo[axis] + road_hi[axis]) / 2.0
        else:
            centre[axis] = np.clip(centre[axis], road_lo[axis] + size[axis] / 2.0, road_hi[axis] - size[axis] / 2.0)
    return centre - size / 2.0, centre + size / 2.0


def _road_box(log: EpisodeLog, margin: float) -> tuple[np.ndarray, np.ndarray]:
    pts = [lane for lane in log.lanes if len(lane)]
    if not pts:
        xy = log["state"][:, log.ego, :2]
        xy = xy[np.isfinite(xy).all(axis=1)]
        return xy.min(0) - margin, xy.max(0) + margin
    allp = np.concatenate(pts).astype(np.float64)
    return allp.min(0) - margin, allp.max(0) + margin


def _legend_handles():
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Patch(facecolor=EGO_COLOUR, edgecolor="k", label="ego"),
            Patch(facecolor=OTHER_COLOUR, edgecolor="k", label="traffic"),
            Patch(facecolor=CRASHED_COLOUR, edgecolor="k", label="crashed"),
            Line2D([], [], color=MODE_RGB, lw=2.0, label="predicted modes (darker = likelier)"),
            Line2D([], [], color=PLAN_COLOUR, lw=2.0, label="ego plan"),
            Line2D([], [], color=ROUTE_COLOUR, lw=1.0, alpha=0.6, label="ego route"),
            Line2D([], [], color=EGO_COLOUR, marker="*", lw=0, markersize=12, label="collision")]


@dataclass(frozen=True)
class EpisodeDrawing:
    """What every frame of one episode draws the same: the road (lane strips [M, P, 2], lane edges and
    centre lines [L, P, 2]), the route [R, 2], the forecasts (modes [rows, K modes, T steps, 2] with
    their probabilities [rows, K]), the first collision and the road's box."""

    strips: list[np.ndarray]
    edges: list[np.ndarray]
    lanes: list[np.ndarray]
    route: np.ndarray
    pred_step: np.ndarray
    pred_traj: np.ndarray | None
    pred_probs: np.ndarray
    hit_step: int | None
    hit_with: int | None
    hit_label: str
    road_lo: np.ndarray
    road_hi: np.ndarray


def episode_drawing(log: EpisodeLog, config: RenderConfig) -> EpisodeDrawing:
    from sim.evaluation.metrics import episode_metrics

    lanes, widths = log.lanes, log["lane_width"]
    edges = [seg for lane, w in zip(lanes, widths) if len(lane) > 1 for seg in _lane_edges(lane, float(w))]
    strips = [np.concatenate([a, b[::-1]]) for lane, w in zip(lanes, widths) if len(lane) > 1
              for a, b in [_lane_edges(lane, float(w))]]
    pred_step = log["pred_step"]
    metrics = episode_metrics(log)
    hit_step = metrics.get("collision_step")
    fault = "ego at fault" if metrics.get("collision_at_fault") else "not at fault"
    road_lo, road_hi = _road_box(log, config.road_margin_m)
    return EpisodeDrawing(
        strips=strips, edges=edges, lanes=lanes, route=log["route_line"], pred_step=pred_step,
        pred_traj=log.pred_traj() if pred_step.size else None, pred_probs=log["pred_probs"],
        hit_step=hit_step, hit_with=metrics.get("collision_with"),
        hit_label=f"COLLISION: {metrics.get('collision_type')}, {fault}" if hit_step is not None else "",
        road_lo=road_lo, road_hi=road_hi)


def _draw_road(ax, drawing: EpisodeDrawing) -> None:
    from matplotlib.collections import LineCollection, PolyCollection

    ax.set_facecolor("#f7f7f7")
    if drawing.strips:
        ax.add_collection(PolyCollection(drawing.strips, facecolors=ROAD_FACE, edgecolors="none"))
    if drawing.edges:
        ax.add_collection(LineCollection(drawing.edges, colors=LANE_COLOUR, linewidths=0.8))
    if drawing.lanes:
        ax.add_collection(LineCollection([l for l in drawing.lanes if len(l) > 1], colors=LANE_COLOUR,
                                         linewidths=0.5, linestyles="dashed"))
    route = drawing.route
    if len(route) > 1:
        ax.plot(route[:, 0], route[:, 1], color=ROUTE_COLOUR, lw=1.0, alpha=0.6)


def _draw_vehicles(ax, log: EpisodeLog, step: int) -> np.ndarray:
    """Every present vehicle's box at `step`; returns their states [N present, state]."""
    from matplotlib.collections import PolyCollection

    idx = np.flatnonzero(log["present"][step])
    st = log["state"][step, idx].astype(np.float64)
    size, crashed = log["vehicle_size"], log["crashed"]
    polys = box_corners(st[:, :2], st[:, 2], size[idx, 0], size[idx, 1])
    colours = [EGO_COLOUR if j == log.ego else (CRASHED_COLOUR if crashed[step, j] else OTHER_COLOUR) for j in idx]
    ax.add_collection(PolyCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.6, zorder=3))
    return st


def _draw_forecasts(ax, drawing: EpisodeDrawing, step: int, config: RenderConfig) -> None:
    """The modes forecast at `step`, shaded and widened by probability."""
    from matplotlib.collections import LineCollection

    rows = np.flatnonzero(drawing.pred_step == step)
    if not rows.size or drawing.pred_traj is None:
        return
    segs, shade = [], []
    for r in rows:
        for k in range(drawing.pred_traj.shape[1]):
            segs.append(drawing.pred_traj[r, k])
            shade.append(float(drawing.pred_probs[r, k]))
    p = np.clip(np.asarray(shade), 0.0, 1.0)
    rgba = np.zeros((len(segs), 4))
    rgba[:, :3] = MODE_RGB
    rgba[:, 3] = config.mode_min_alpha + (1.0 - config.mode_min_alpha) * p
    ax.add_collection(LineCollection(segs, colors=rgba, linewidths=0.6 + config.mode_max_width * p, zorder=2))


def _draw_plan_and_contact(ax, log: EpisodeLog, drawing: EpisodeDrawing, step: int) -> bool:
    """The ego's plan, and the contact point on the collision step; True on that step."""
    plan = log["plan_states"][step]
    if np.isfinite(plan[:, :2]).all():
        ax.plot(plan[:, 0], plan[:, 1], color=PLAN_COLOUR, lw=2.0, zorder=4)
    is_hit = drawing.hit_step is not None and step == drawing.hit_step
    if is_hit and drawing.hit_with is not None:
        state = log["state"]
        j = int(np.flatnonzero(log["vehicle_id"] == drawing.hit_with)[0])
        contact = (state[step, log.ego, :2].astype(np.float64) + state[step, j, :2].astype(np.float64)) / 2.0
        ax.plot(*contact, marker="*", color=EGO_COLOUR, markersize=22, markeredgecolor="k", zorder=5)
    return is_hit


def _frame_view(ax, log: EpisodeLog, drawing: EpisodeDrawing, step: int, st: np.ndarray, is_hit: bool,
                config: RenderConfig) -> None:
    """The view around the ego (y down, as highway-env draws it), the border and the legend."""
    present = log["present"]
    centre = log["state"][step, log.ego, :2] if present[step, log.ego] else np.nanmean(st[:, :2], axis=0)
    lo, hi = view_window(drawing.road_lo, drawing.road_hi, centre, config)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(hi[1], lo[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_edgecolor(EGO_COLOUR if is_hit else "#999999")
        spine.set_linewidth(4.0 if is_hit else 0.8)
    ax.legend(handles=_legend_handles(), loc="lower left", fontsize=7, framealpha=0.85, ncol=4)


def _frame_title(fig, log: EpisodeLog, drawing: EpisodeDrawing, step: int, is_hit: bool) -> None:
    state, present, ego, meta = log["state"], log["present"], log.ego, log.meta
    speed = float(state[step, ego, 3]) if present[step, ego] else float("nan")
    mode = "policy" if log["policy_active"][step] else "warm-up (IDM)"
    fig.suptitle(
        f"{meta.get('scenario', '?')} | {meta.get('policy', '?')} | seed {meta.get('seed', '?')}   "
        f"t = {step * log.step_s:4.1f} s   v = {speed:4.1f} m/s   {mode}"
        + (f"\n{drawing.hit_label}" if is_hit else ("\n(crashed)" if log["crashed"][step, ego] else "\n")),
        fontsize=10, color=EGO_COLOUR if is_hit else "black", y=0.995, va="top",
    )


#: Height above the view for the two title lines [inch].
TITLE_HEIGHT_IN = 0.55


def render_frames(log: EpisodeLog, config: RenderConfig = RenderConfig()) -> list[np.ndarray]:
    """RGB frames [H, W, 3] uint8 of the episode, one per `config.every` steps (the collision step always
    included and held `collision_hold_frames` frames)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    drawing = episode_drawing(log, config)
    lo0, hi0 = view_window(drawing.road_lo, drawing.road_hi, np.zeros(2), config)
    aspect = (hi0[0] - lo0[0]) / (hi0[1] - lo0[1])
    fig = Figure(figsize=(config.width_in, config.width_in / aspect + TITLE_HEIGHT_IN), dpi=config.dpi)
    canvas = FigureCanvasAgg(fig)
    plot_h = (config.width_in / aspect) / (config.width_in / aspect + TITLE_HEIGHT_IN)
    ax = fig.add_axes((0.0, 0.0, 1.0, plot_h))
    steps = list(range(0, log.num_steps, max(1, config.every)))
    if drawing.hit_step is not None and drawing.hit_step not in steps:
        steps = sorted(steps + [drawing.hit_step])
    frames = []
    for step in steps:
        ax.clear()
        _draw_road(ax, drawing)
        st = _draw_vehicles(ax, log, step)
        _draw_forecasts(ax, drawing, step, config)
        is_hit = _draw_plan_and_contact(ax, log, drawing, step)
        _frame_view(ax, log, drawing, step, st, is_hit, config)
        _frame_title(fig, log, drawing, step, is_hit)
        canvas.draw()
        frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        frames.extend([frame] * (config.collision_hold_frames if is_hit else 1))
    return frames


def write_gif(log: EpisodeLog, path: str | Path, config: RenderConfig = RenderConfig()) -> Path:
    """Render the episode and write it as a looping GIF, atomically.

    One palette for all frames, taken from a sample of them, and no dithering: the view moves
    with the ego, so frames differ everywhere, and per-frame palettes with dithering noise
    would double the file size.
    """
    from PIL import Image

    frames = render_frames(log, config)
    sample = np.concatenate(frames[:: max(1, len(frames) // 8)], axis=0)
    palette = Image.fromarray(sample).quantize(colors=config.gif_colours, method=Image.Quantize.MEDIANCUT,
                                               dither=Image.Dither.NONE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]

    def save(tmp: str) -> None:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=config.frame_ms,
                       loop=0)

    return write_atomic(path, save)
