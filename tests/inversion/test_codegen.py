"""The compiler of symbolic expressions to vectorized numpy.
"""

import numpy as np
import pytest


def test_symbolic_compiler_matches_evaluate():
    import pydrake.symbolic as sym

    from drake_stableinv.inversion.codegen import CompileExpressions

    x = sym.MakeVectorVariable(3, "x")
    exprs = [
        sym.sin(x[0]) * sym.cos(x[1]) + sym.pow(x[2], 2) - 3.0 * x[0] * x[1] / (2.0 + x[2] * x[2]),
        sym.atan2(x[0], 1.0 + x[1] * x[1]) + sym.exp(-x[2]) + sym.sqrt(1.0 + x[0] * x[0]),
        sym.min(x[0], x[1]) - sym.max(x[1], x[2]) + sym.pow(x[0] * x[0] + 1.0, x[1]),
        sym.sin(x[0]) * sym.cos(x[1]) + 1.5,  # shares a subexpression with the first
        2.0,
    ]
    f = CompileExpressions(exprs, list(x))
    rng = np.random.default_rng(5)
    X = rng.uniform(-1.0, 1.0, (3, 7))
    out = f(X)
    assert out.shape == (5, 7)
    for k in range(7):
        env = {v: X[i, k] for i, v in enumerate(x)}
        ref = [float(sym.Evaluate(np.array([e]), env)[0, 0]) if not isinstance(e, float) else e
               for e in exprs]
        np.testing.assert_allclose(out[:, k], ref, rtol=1e-14, atol=1e-14)
    # one sample runs a float program: the same values (to round-off of libm vs numpy)
    for k in range(7):
        one = f(X[:, k : k + 1])
        assert one.shape == (5, 1)
        np.testing.assert_allclose(one[:, 0], out[:, k], rtol=1e-14, atol=1e-14)
    y = sym.MakeVectorVariable(1, "y")
    with pytest.raises(ValueError, match="free variable"):
        CompileExpressions([x[0] + y[0]], list(x))


def test_symbolic_compiler_one_sample_keeps_numpy_semantics():
    """Where Python's math raises or goes complex, one sample gives numpy's inf / nan."""
    import pydrake.symbolic as sym

    from drake_stableinv.inversion.codegen import CompileExpressions

    x = sym.MakeVectorVariable(2, "x")
    f = CompileExpressions([sym.log(x[0]), 1.0 / x[0], sym.sqrt(x[1]), sym.pow(x[1], 0.5),
                            sym.min(x[0], x[1]), sym.max(x[1], x[0]), sym.exp(1000.0 * x[0] + 1.0)],
                           list(x))
    with np.errstate(all="ignore"):
        for point in ([0.0, -1.0], [np.nan, 2.0], [1.0, np.nan]):
            X = np.array(point)[:, None]
            np.testing.assert_array_equal(f(X)[:, 0], f(np.repeat(X, 3, axis=1))[:, 0])


def test_negations_are_subtracted_and_constant_outputs_stored_at_once():
    """``a - b * c`` (Drake: ``a + (-1) b c``) is one subtraction, not a negation and an addition;
    negated products keep their sign inside powers and function arguments; constant outputs
    (the zeros of a Jacobian) are one store per value; values as Drake evaluates them."""
    import pydrake.symbolic as sym

    from drake_stableinv.inversion import codegen

    x = sym.MakeVectorVariable(3, "x")
    exprs = [x[0] - x[1] * x[2], -(x[1] * x[2]), x[2] - x[0] * x[1] + 2.0,
             sym.pow(-(x[0] * x[1]), 4.0), sym.sqrt(1.0 - x[0] * x[1]), sym.cos(-(x[0] * x[2])),
             0.0, 1.5, 0.0, -(x[0])]
    lines, outs = codegen._Emit(exprs, {v.get_id(): i for i, v in enumerate(x)})
    body = codegen._Program(lines, outs)
    source = "\n".join(body)
    assert " - " in source and "-(" not in source.replace("(-t", "")
    assert "out[[6, 8]] = 0.0" in source
    f = codegen.CompileExpressions(exprs, list(x))
    X = np.random.default_rng(2).uniform(-0.9, 0.9, (3, 6))
    for K in (6, 1):
        out = f(X[:, :K])
        for k in range(K):
            env = {v: X[i, k] for i, v in enumerate(x)}
            ref = [float(sym.Evaluate(np.array([e]), env)[0, 0]) if not isinstance(e, float)
                   else e for e in exprs]
            np.testing.assert_allclose(out[:, k], ref, rtol=1e-14, atol=1e-15)
