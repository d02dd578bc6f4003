"""contingency_problem's numpy side: BufferedCall gives a Function's plain call values bitwise (a
tiny Function), and pair_params moves a slot layout's parameters onto the tree's neighbour-mode
pairs; no problem build."""
import casadi as ca
import numpy as np
import pytest

from planner.contingency_problem import BufferedCall


def test_a_buffered_call_gives_the_plain_calls_values_bitwise():
    U, P = ca.SX.sym("U", 3), ca.SX.sym("P", 4)
    f = ca.Function("f", [U, P], [ca.vertcat(ca.sumsqr(U - P[:3]), ca.sin(U[0]) * P[3], ca.fmax(0, U[1] - P[0]))])
    call = BufferedCall(f)
    rng = np.random.default_rng(0)
    for _ in range(3):
        u, p = rng.normal(size=3), rng.normal(size=4)
        out = call(u, p)
        np.testing.assert_array_equal(out, np.array(f(u, p)).ravel())
        out[:] = 0.0  # a copy: the next call is not changed by it
    assert call(u, p)[0] == float(f(u, p)[0])


def test_pair_params_moves_the_weighted_modes_onto_pairs_with_their_slots_margins():
    from planner.contingency_problem import pair_capacities, pair_params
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
    with pytest.raises(ValueError, match="7 neighbour-mode pairs do not fit a tree problem of 6"):
        pair_params(robust, params, pairs_layout, np.zeros((7, 2), int))
    assert pair_capacities(PlannerConfig()) == (12, 24, 36, 48, 60)
