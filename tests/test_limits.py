"""drake_stableinv._limits: bad arguments of the core API are a ValueError naming the argument,
and inverses that would not fit in memory are refused before anything is allocated (the issue's
API calls)."""

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv import _limits

A = np.array([[0, 1, 0], [0, 0, 1], [-6, -11, -6]], dtype=float)
B = np.array([[0], [0], [1]], dtype=float)
C = np.array([[1, -1, 0]], dtype=float)
MOVE = dsi.Cycloidal(0.0, 1.0, [0.0], [1.0])


def _Plant(A=A, C=C):
    return LinearSystem(A, B, C, np.zeros((1, 1)))


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"output_port_index": 0.5}, "output_port_index must be a port index (int) or a port name"),
    ({"input_port_index": True}, "input_port_index must be a port index"),
    ({"window": 5.0}, "window must be a pair (t_a, t_b)"),
    ({"window": (3.0, -3.0)}, "window must have t_a < t_b"),
    ({"window": (-5.0, float("nan"))}, "window must be a pair (t_a, t_b) of finite times"),
    ({"tolerance": "x"}, "tolerance must be a number in (0, 1)"),
    ({"tolerance": 2.0}, "tolerance must be a number in (0, 1)"),
    ({"time_step": "fast"}, "time_step must be positive"),
    ({"time_step": 0.0}, "time_step must be positive"),
])
def test_bad_arguments_name_the_argument(kwargs, needle):
    with pytest.raises(ValueError) as info:
        dsi.ComputeStableInverse(_Plant(), MOVE, **kwargs)
    assert needle in str(info.value)


def test_port_index_types():
    from pydrake.systems.framework import OutputPortIndex

    assert _limits.CheckPortIndex(np.int64(1), "x") == 1
    assert _limits.CheckPortIndex(OutputPortIndex(0), "x") == 0
    result = dsi.ComputeStableInverse(_Plant(), MOVE, output_port_index=0)
    assert result.times.size > 100
    with pytest.raises(ValueError, match="output_port_index must be a port index"):
        dsi.AnalyzeZeroDynamics(_Plant(), None, output_port_index=0.5)


def test_a_context_of_another_system_is_named():
    other = _Plant()
    with pytest.raises(ValueError, match="context was not created by this system"):
        dsi.ComputeStableInverse(_Plant(), MOVE, context=other.CreateDefaultContext())
    with pytest.raises(ValueError, match="context was not created by this system"):
        dsi.AnalyzeZeroDynamics(_Plant(), other.CreateDefaultContext())


def test_non_finite_matrices_are_named():
    A_nan, C_inf = A.copy(), C.copy()
    A_nan[1, 1] = np.nan
    C_inf[0, 2] = np.inf
    with pytest.raises(ValueError, match="NaN in A"):
        dsi.ComputeStableInverse(_Plant(A=A_nan), MOVE)
    with pytest.raises(ValueError, match="infinite values in C"):
        dsi.ComputeStableInverse(_Plant(C=C_inf), MOVE)
    # with a context (whose linearization would be kept): refused on every call, never kept
    plant = _Plant(A=A_nan)
    context = plant.CreateDefaultContext()
    for _ in range(2):
        with pytest.raises(ValueError, match="NaN in A"):
            dsi.ComputeStableInverse(plant, MOVE, context=context)


@pytest.mark.parametrize(("make", "needle"), [
    (lambda: dsi.ComputeStableInverse(_Plant(), dsi.Cycloidal(0.0, 1e-9, [0.0], [1.0])),
     "y_d (a move of 1e-09 s"),
    (lambda: dsi.ComputeStableInverse(_Plant(), MOVE, window=(-1e5, 1e5)),
     "window=(-100000, 100000)"),
    (lambda: dsi.ComputeStableInverse(_Plant(), MOVE, time_step=1e-9), "time_step=1e-09 s"),
])
def test_inverses_too_large_for_memory_are_refused_before_allocating(make, needle, monkeypatch):
    """The issue: Cycloidal(0, 1e-9) asked for 42 TiB, window=(-1e5, 1e5) for 8.4 GiB.  Refused
    at once, naming the argument, the sample count and what fits (here a 1 GiB budget)."""
    monkeypatch.setenv("STABLEINV_MAX_MEMORY", "1G")
    with pytest.raises(ValueError) as info:
        make()
    message = str(info.value)
    assert needle in message and "samples" in message and "at most" in message
    assert "1 GiB (STABLEINV_MAX_MEMORY)" in message or "half the memory" in message


def test_the_budget_counts_like_the_grid_and_parses_sizes(monkeypatch):
    # every break a node, each segment in steps of at most time_step
    assert _limits.CountSamples((0.0, 1.0), [0.25], 0.1) == 1 + 3 + 8
    # repeated, unsorted, outside the window, NaN: the distinct breaks inside count
    assert _limits.CountSamples((0.0, 1.0), [0.75, 0.25, np.nan, 0.25, 1.0, -2.0, 0.75],
                                0.1) == 1 + 3 + 5 + 3
    assert _limits.CountSamples((0.0, 1.0), np.array([[0.25], [0.25]]), 0.1) == 1 + 3 + 8
    assert _limits._ParseBytes("512M") == 512 * 2**20 and _limits._ParseBytes("2GiB") == 2 * 2**30
    assert _limits._ParseBytes("lots") is None
    monkeypatch.setenv("STABLEINV_MAX_MEMORY", "lots")
    with pytest.raises(ValueError, match="STABLEINV_MAX_MEMORY must be a size"):
        _limits.MemoryBudget()
    monkeypatch.setenv("STABLEINV_MAX_MEMORY", "1M")
    monkeypatch.setattr(_limits, "_AvailableMemory", lambda: 64 * 2**30)
    assert _limits.MemoryBudget() == (2**20, "STABLEINV_MAX_MEMORY")
    monkeypatch.setattr(_limits, "_AvailableMemory", lambda: 2**20)
    assert _limits.MemoryBudget() == (2**19, "half the memory available")


def test_a_time_step_that_cannot_resolve_the_zero_dynamics_is_refused():
    """The nonlinear methods need time_step |lambda| <= 100 (two-link arm with alpha_d = 100:
    |lambda| = 2.6e5 1/s at the chapter's 5 ms ran for minutes and ended without a result)."""
    with pytest.raises(ValueError, match=r"time_step=0.01 s does not resolve the zero dynamics"):
        _limits.CheckStepResolution(0.01, [-2e4, 3.0 + 1j])
    _limits.CheckStepResolution(0.01, [-1e4, 3.0 + 1j])  # exactly 100: accepted


@pytest.mark.parametrize("k", [1e4, 1e12, 1e14])
def test_a_stiff_spring_keeps_its_relative_degree(k):
    """The relative-degree threshold is relative to the magnitudes that meet the output row (the
    issue: ``--set k1=1e12`` said "output 0 is not affected by any input").  Two masses ``m1 =
    2``, ``m2 = 3`` on a spring ``k``, force on ``m1``, output ``x1``: relative degree 2 and
    decoupling ``C A B = 1/m1``, whatever ``k`` (closed form); the stiff spring puts ``k`` into
    ``A`` but never into ``C A B``."""
    from drake_stableinv.inversion.analysis import MakeLinearNormalForm

    m1, m2 = 2.0, 3.0
    A2 = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / m1, k / m1, 0, 0], [k / m2, -k / m2, 0, 0]])
    B2 = np.array([[0], [0], [1 / m1], [0]])
    nf = MakeLinearNormalForm(A2, B2, np.array([[1.0, 0, 0, 0]]))
    assert tuple(nf.relative_degree) == (2,)
    assert nf.beta[0, 0] == pytest.approx(1 / m1, rel=1e-12)
    # the zero dynamics: x1 held, m2 on the spring: +- j sqrt(k / m2) (closed form)
    ev = np.sort_complex(np.linalg.eigvals(nf.A_zd))
    np.testing.assert_allclose(np.abs(ev.imag), np.sqrt(k / m2), rtol=1e-9)
    assert np.all(np.abs(ev.real) <= 1e-6 * np.sqrt(k / m2))


def test_the_flexible_joint_keeps_its_decoupling_at_any_joint_stiffness():
    """The issue's ``k1 = 1e12``: the decoupling value of the flexible joint is 0.2 at the
    thesis's stiffness and stays so (it does not involve ``k1``)."""
    import dataclasses

    from drake_stableinv.robots.flexible_joint import FlexibleJointParams, FlexibleJointPlant

    values = []
    for k1 in (None, 1e10, 1e12, 1e14):
        params = FlexibleJointParams()
        if k1 is not None:
            params = dataclasses.replace(params, k1=k1)
        plant = FlexibleJointPlant(params)
        zd = dsi.AnalyzeZeroDynamics(plant, plant.CreateDefaultContext(), output_port_index="y")
        assert zd.relative_degree == (2,)
        values.append(float(np.asarray(zd.decoupling_matrix)[0, 0]))
    np.testing.assert_allclose(values, values[0], rtol=1e-9)
    assert values[0] == pytest.approx(0.2, rel=1e-3)


def test_available_memory_is_the_meminfo_line():
    """``MemAvailable`` of ``/proc/meminfo`` (kB -> bytes), found on any line, None without it;
    on this machine the read agrees with a plain text parse of the file (taken just before: the
    number moves a little)."""
    sample = b"MemTotal:       32000000 kB\nMemFree:         1000 kB\nMemAvailable:    2500 kB\n"
    assert _limits._MemAvailable(sample) == 2500 * 1024
    assert _limits._MemAvailable(b"MemTotal: 1 kB\nMemFree: 2 kB\n") is None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            text = [line for line in f if line.startswith("MemAvailable:")]
    except OSError:
        pytest.skip("no /proc/meminfo")
    if not text:
        pytest.skip("no MemAvailable line")
    expected = float(text[0].split()[1]) * 1024
    assert abs(_limits._AvailableMemory() - expected) <= 0.1 * expected
