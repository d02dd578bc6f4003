"""contingency_problem's numpy side: BufferedCall gives a Function's plain call values bitwise (a
tiny Function of two outputs); no problem build."""
import casadi as ca
import numpy as np

from planner.contingency_problem import BufferedCall


def test_a_buffered_call_gives_the_plain_calls_values_bitwise():
    U, P = ca.SX.sym("U", 3), ca.SX.sym("P", 4)
    f = ca.Function("f", [U, P], [ca.vertcat(ca.sumsqr(U - P[:3]), ca.sin(U[0]) * P[3], ca.fmax(0, U[1] - P[0])),
                                  U * P[3]])
    call = BufferedCall(f)
    rng = np.random.default_rng(0)
    for _ in range(3):
        u, p = rng.normal(size=3), rng.normal(size=4)
        outs = call.outputs(u, p)
        for out, plain in zip(outs, f(u, p)):
            np.testing.assert_array_equal(out, np.array(plain).ravel())
        outs[0][:] = 0.0  # copies: the next call is not changed by them
    assert call.outputs(u, p)[0][0] == float(f(u, p)[0][0])
