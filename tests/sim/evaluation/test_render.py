"""Episode GIF frames: wide enough, fitted to the road, the collision frame marked and held."""
import numpy as np

from sim.evaluation.render import RenderConfig, render_frames, view_window
from tests.sim.episode_fixtures import build_log, constant_speed_track


def test_view_is_fitted_to_a_straight_road():
    # A 400 m x 8 m road: the widest view (2.5:1), centred across the road, following the ego along it.
    lo, hi = view_window(np.array([0.0, -6.0]), np.array([400.0, 10.0]), np.array([200.0, 0.0]))
    width, height = hi - lo
    assert width / height == 2.5 and (lo[1] + hi[1]) / 2 == 2.0 and (lo[0] + hi[0]) / 2 == 200.0
    # Near the road's start the view stays on the road instead of showing what lies before it.
    lo, _ = view_window(np.array([0.0, -6.0]), np.array([400.0, 10.0]), np.array([5.0, 0.0]))
    assert lo[0] == 0.0
    # A junction (square road box) gets a square view.
    lo, hi = view_window(np.array([0.0, 0.0]), np.array([200.0, 200.0]), np.array([100.0, 100.0]))
    assert (hi - lo)[0] == (hi - lo)[1]


def test_frames_are_wide_and_the_collision_frame_is_marked():
    steps = 31
    ego = constant_speed_track(0.0, 0.0, 20.0, steps)
    lead = constant_speed_track(30.0, 0.0, 10.0, steps)
    preds = {s: np.repeat(np.stack([ego[s + 1:s + 4, :2], lead[s + 1:s + 4, :2]])[:, None], 2, axis=1)
             for s in range(3)}
    log = build_log({0: ego, 1: lead}, crashed={0: 25, 1: 25}, predictions=preds)
    config = RenderConfig(every=4, collision_hold_frames=3)
    frames = render_frames(log, config)
    assert all(f.shape[1] >= 640 for f in frames)
    # Steps 0, 4, ..., 28 plus the collision step 25 (held 3 frames): 8 + 3 frames.
    assert len(frames) == 8 + 3
    hit = frames[7]  # steps 0..24 are frames 0..6, then step 25
    assert np.array_equal(hit, frames[8]) and np.array_equal(hit, frames[9])
    # The marked frame has a red border (the ego colour) that an unmarked frame lacks.
    red = np.array([0xd6, 0x27, 0x28])
    border_red = lambda f: int((np.abs(f[:, :4].astype(int) - red).sum(-1) < 40).sum())  # noqa: E731
    assert border_red(hit) > 10 * max(1, border_red(frames[0]))


def test_gif_file_is_written_with_every_frame(tmp_path):
    from PIL import Image

    from sim.evaluation.render import write_gif

    log = build_log({0: constant_speed_track(0.0, 0.0, 10.0, 13)})
    path = write_gif(log, tmp_path / "e.gif", RenderConfig(every=3))
    with Image.open(path) as im:
        assert im.n_frames == 5 and im.size[0] >= 640  # steps 0, 3, 6, 9, 12
