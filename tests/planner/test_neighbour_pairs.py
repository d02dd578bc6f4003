"""neighbour_pairs' numpy side: pair_params moves a slot layout's parameters onto a pair layout, and
out_of_reach declares out of reach only modes no bounded plan brings near; no problem build."""
import numpy as np
import pytest


def test_pair_params_moves_the_weighted_modes_onto_pairs_with_their_slots_margins():
    from planner.neighbour_pairs import pair_capacities, pair_params
    from planner.residuals import ProblemLayout
    from planner import PlannerConfig

    T, M, K = 5, 3, 4
    robust, pairs_layout = ProblemLayout(T, M, K), ProblemLayout(2, 6, 1)
    rng = np.random.default_rng(1)
    params = rng.normal(size=robust.size)
    pairs = np.array([[0, 1], [2, 0], [2, 3]])
    out = pair_params(robust, params, pairs_layout, pairs, yield_limit=np.full(2, 7.0))
    pos, w = robust.block(params, "nbr_pos"), robust.block(params, "nbr_sqrt_weight")
    np.testing.assert_array_equal(pairs_layout.block(out, "nbr_pos")[:3, 0], pos[[0, 2, 2], [1, 0, 3], :2])
    np.testing.assert_array_equal(pairs_layout.block(out, "nbr_sqrt_weight")[:, 0], [w[0, 1], w[2, 0], w[2, 3], 0, 0, 0])
    np.testing.assert_array_equal(pairs_layout.block(out, "nbr_margin")[:3], robust.block(params, "nbr_margin")[[0, 2, 2]])
    np.testing.assert_array_equal(pairs_layout.block(out, "nbr_dir")[3:, 0, :, 0], 1.0)  # empty pairs as empty slots
    np.testing.assert_array_equal(pairs_layout.block(out, "ref_xy"), robust.block(params, "ref_xy")[:2])
    np.testing.assert_array_equal(pairs_layout.block(out, "yield_limit"), [7.0, 7.0])
    with pytest.raises(ValueError, match="7 neighbour-mode pairs do not fit a pair layout of 6"):
        pair_params(robust, params, pairs_layout, np.zeros((7, 2), int))
    assert pair_capacities(PlannerConfig()) == (12, 24, 36, 48, 60)


def _unclamped_rollout(state0, controls, dt, wheelbase):
    """[T, 4] states of the solver's model: explicit Euler, the speed not clamped (it may reverse)."""
    from motion.bicycle import euler_update, slip_angle

    x, y, psi, v = state0
    out = []
    for a, delta in controls:
        x, y, psi, v = euler_update(x, y, psi, v, a, slip_angle(delta), dt, wheelbase)
        out.append((x, y, psi, v))
    return np.array(out)


@pytest.mark.parametrize("lower, upper", [(-4.0, 4.0), (-4.0, 2.0)])
def test_modes_declared_out_of_reach_stay_beyond_the_solvers_reach_under_any_bounded_controls(lower, upper):
    from planner.neighbour_pairs import out_of_reach
    from planner.solver import CANDIDATE_REACH
    from planner import PlannerConfig

    cfg = PlannerConfig()
    T, M, K = cfg.horizon_steps, 3, 3
    state0 = np.array([0.0, 0.0, 0.0, 15.0])
    t = np.arange(1, T + 1) * cfg.step_s
    pos = np.zeros((M, K, T, 2))
    for k, gap in enumerate((30.0, 60.0, 90.0)):  # ahead in lane, oncoming, and behind
        pos[0, k, :, 0] = gap + 10.0 * t
        pos[1, k, :, 0] = gap + 40.0 - 15.0 * t
        pos[1, k, :, 1] = 3.5
        pos[2, k, :, 0] = -gap - 5.0 * t
    offsets = np.array([-1.5, 0.0, 1.5])
    margin = np.array([[1.2, 2.6], [1.2, 2.6], [1.2, 2.6]])
    far = out_of_reach(pos, margin, offsets, state0, lower, upper, cfg.step_s)
    assert far.shape == (M, K) and not far[:, 0].any() and far[0, 2]  # 30 m ahead is within reach, 90 m is not
    if upper < -lower:  # the ego cannot catch up with the car 60 m ahead at +2 m/s^2, it can at +4
        assert far[0, 1]
    rng = np.random.default_rng(0)
    reach = (1.0 + offsets.max()) * CANDIDATE_REACH
    extremes = [np.full(T, upper), np.full(T, lower)]  # full throttle ahead, full braking into reverse
    for i in range(202):  # any accelerations within the bounds and any steering keep the far modes out of reach
        accel = extremes[i] if i < 2 else rng.uniform(lower, upper, T)
        controls = np.column_stack([accel, np.zeros(T) if i < 2 else rng.uniform(-0.5, 0.5, T)])
        states = _unclamped_rollout(state0, controls, cfg.step_s, cfg.wheelbase)
        discs = states[:, None, :2] + offsets[None, :, None] * np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])],
                                                                        axis=1)[:, None]  # [T, D, 2]
        for m, k in np.argwhere(far):
            gap = np.linalg.norm(discs - pos[m, k][:, None], axis=-1) - margin[m, 0]  # >= distance to the capsule axis
            assert np.all(gap - margin[m, 1] > reach)
