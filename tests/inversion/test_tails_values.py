"""The values-only evaluation of the reference dynamics that the closed-form tails use
(reference_dynamics._EvaluateValues: the junction criterion's remainders need zdot, the tails'
deviations u) equals the full evaluation bit for bit, on every call the default nonlinear call
makes, on the flexible joint (mechanical and Drake-system constructions) and on Drake's
cart-pole SDF (benchmarks.run.MakeRobot)."""

import numpy as np
import pytest

import drake_stableinv as dsi
from benchmarks.run import MakeRobot
from drake_stableinv.chapters import ch5
from drake_stableinv.inversion import reference_dynamics, tails
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant


def _SameBits(a, b):
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a, b)  # == element by element: no tolerance


def _Checked(calls):
    """``_EvaluateValues`` that checks each answer against ``rd.Evaluate`` on the same input."""
    orig = reference_dynamics._EvaluateValues

    def checked(rd, Y, z, need=("zdot", "u"), u_guess=None):
        out = orig(rd, Y, z, need, u_guess)
        full = rd.Evaluate(Y, z, jacobian=False, u_guess=u_guess)
        for name in ("zdot", "u"):
            if name in need:
                _SameBits(getattr(out, name), getattr(full, name))
            else:
                assert getattr(out, name) is None
        calls.append((rd, z.shape[1], tuple(need), Y, z))
        return out

    return checked


@pytest.mark.parametrize("case", ["flexible-joint", "flexible-joint-system", "cart-pole"])
def test_values_only_equal_the_full_evaluation_bit_for_bit(monkeypatch, case):
    if case == "cart-pole":
        robot = MakeRobot("cart-pole")
        plant, ref, context, kw = robot.plant, robot.reference, robot.context, {}
    else:
        plant, ref = FlexibleJointPlant(), ch5.ThesisReference()
        context = ch5.MakeStartContext(plant, 0.0)
        kw = {"reference_dynamics": "system"} if case.endswith("system") else {}
    calls = []
    monkeypatch.setattr(tails, "_EvaluateValues", _Checked(calls))
    dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                             tolerance=1e-3, **kw)
    needs = {c[2] for c in calls}
    assert ("zdot",) in needs and ("u",) in needs  # the remainders and the deviations
    assert max(c[1] for c in calls) > 100  # the junction profiles, thousands of points
    # more points than one block of an evaluation (_batch._BLOCK): the same blocks
    big = max(calls, key=lambda c: c[1])
    rd, Y, z = big[0], big[3], big[4]
    assert rd.fast_path != "none" and hasattr(rd, "_ValuesBlock")
    K = 7000
    idx = np.arange(K) % z.shape[1]
    rng = np.random.default_rng(17)
    Y, z = Y[..., idx], z[:, idx] + 1e-2 * rng.standard_normal((z.shape[0], K))
    full = rd.Evaluate(Y, z)
    out = reference_dynamics._EvaluateValues(rd, Y, z)
    _SameBits(out.zdot, full.zdot)
    _SameBits(out.u, full.u)


def test_one_by_one_safe_inverse_equals_lapack_bit_for_bit():
    """The 1 x 1 inverses of _batch._SafeInverse (one division per sample) against
    np.linalg.inv (LAPACK), over the whole exponent range, with zeros, tiny, infinite and NaN
    entries (which send np.linalg.inv to the path that flags and replaces them)."""
    from drake_stableinv.inversion._batch import _SafeInverse

    rng = np.random.default_rng(1)
    n = 20000
    with np.errstate(over="ignore", under="ignore"):
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-310, 308, n)
        _SameBits(_SafeInverse(a[:, None, None])[0], np.linalg.inv(a[:, None, None]))
    a[::97], a[5], a[7], a[9] = 0.0, 1e-301, np.inf, np.nan
    inv, bad = _SafeInverse(a[:, None, None])
    expect_bad = (a == 0) | (np.abs(a) <= 1e-300) | ~np.isfinite(a)
    assert np.array_equal(bad, expect_bad)
    assert np.all(inv[bad] == 1.0)
    with np.errstate(over="ignore"):
        _SameBits(inv[~bad], np.linalg.inv(a[~bad][:, None, None]))
