"""Fast moves of the flexible joint (Ch. 5): the exact tails hold every state to the tolerance.

The 10 ms and 1 ms moves were refused by the a-posteriori check (estimates 1.24e-4 and 1.24e-3,
in the tails) and the check was right: the junctions of the closed-form tails measured the error
of ``x`` against the largest state's excursion (the motor speed, thousands of rad/s), so the
bearing's deflection and speed (ranges of mm and cm/s) were held only to ~1e-4 of their own
size (5.3e-5 measured against a fine uniform inverse).  The references here are independent of
the closed form: the same inverse with collocated tails (no closed form), and a uniform grid
ten times finer (slow)."""

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5
from drake_stableinv.inversion.verification import ErrorBound
from drake_stableinv.robots import FlexibleJointPlant


def _Inverse(tf, **options):
    plant = FlexibleJointPlant()
    context = ch5.MakeStartContext(plant, 0.0)
    ref = dsi.Cycloidal(1.0, tf, [0.0], [0.1])
    return dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                    **options)


def _PerStateError(result, other):
    """Max over the window of ``|x - x_other|`` per state, relative to each state's range, and
    the same for ``u``."""
    t = np.linspace(*result.window, 200001)
    x, u = result.x_d.vector_values(t), result.u_d.vector_values(t)
    xo, uo = other.x_d.vector_values(t), other.u_d.vector_values(t)
    ex = np.abs(x - xo).max(axis=1) / np.ptp(x, axis=1)
    eu = np.abs(u - uo).max(axis=1) / np.ptp(u, axis=1)
    return ex, eu


@pytest.mark.parametrize("tf", [1.01, 1.001])
def test_fast_moves_pass_the_check_and_agree_with_collocated_tails(tf):
    """Before: AccuracyError (1.24e-4 at t = 8.5 s; 1.24e-3 at t = 0.507 s), and the bearing's
    speed off by 5.3e-5 of its range (10 ms move).  The collocated-tail inverse on the same window
    is itself accurate to ~2e-6 per state (against the fine uniform one below)."""
    result = _Inverse(tf)
    assert result.info["tails"]["kind"] == "exact"
    assert 0 < result.error_estimate <= ErrorBound(1e-8)
    assert result.error_estimate < 1e-6  # well inside: not a borderline pass
    other = _Inverse(tf, method="sweep", tails="collocated", window=result.window)
    ex, eu = _PerStateError(result, other)
    assert ex.max() < 1e-5 and eu.max() < 1e-6, (ex, eu)


@pytest.mark.slow
def test_ten_ms_move_agrees_with_a_fine_uniform_inverse_in_every_state():
    """Against a uniform ``h = 2e-4`` s inverse with collocated tails (it agrees with ``h = 1e-4``
    to 3e-7): every state within 1e-6 of its range (before the fix: 5.3e-5 in state 5)."""
    result = _Inverse(1.01)
    fine = _Inverse(1.01, method="sweep", time_step=2e-4, mesh="uniform", tails="collocated",
                    window=result.window)
    ex, eu = _PerStateError(result, fine)
    assert ex.max() < 1e-6 and eu.max() < 1e-6, (ex, eu)
