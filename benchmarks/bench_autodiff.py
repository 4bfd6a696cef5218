"""Cost of the per-sample AutoDiff fallback (``fast_path="none"``: plants without batch hooks or
symbolic support) against one closed-loop simulation, before and after its rework, side by side.

For each case, in one process: the inverse (``method="auto"``, the engine's default grid) on the
fallback, best of ``--repeat`` calls on the same plant object (the first call is excluded); the
same with the evaluation functions of the fallback as they were before (copied below from commit
51285e7 and patched in for the measurement: a loop in Python over the samples with a fresh
``FixValue`` per plant call, repeated samples evaluated again; ``--no-before`` skips it); the
symbolic fast path for reference; and one closed-loop simulation of the same window (plant + LQR
around ``x_d`` + feedforward ``u_d``, Drake's ``runge_kutta3`` at accuracy 1e-6, best of
``2 --repeat``), the convention of ``bench_nonlinear.py`` and ``bench_multibody.py``.  The
timed calls of before, after, the fast path and the simulation are interleaved (the load of a
shared machine drifts).  Also printed: the plant calls per inverse
(``CalcTimeDerivatives`` of the plant or the mechanical terms, counted) against the
simulation's derivative evaluations, the largest difference of ``u_d`` to the fast path, and
with ``--phases`` the plant calls per phase (Newton, mesh error estimates, verification, ...);
``--tolerances``: the default call with a tolerance (1e-8 .. 1e-2) on the cart-pole without a
symbolic form against the same simulation.

Cases: the Python cart-pole of ``tests/systems.py`` (the ``cart-pole/autodiff`` row of
``bench_nonlinear.py``; its result checked through its symbolic form), the same cart-pole
without a symbolic form (``NumericCartPole``: "auto" is the fallback, checked through the plant
one sample at a time; the fast-path column is the symbolic one's), and Drake's cart-pole SDF
as a MultibodyPlant (output the cart, also with the Diagram inverted as a generic system,
``reference_dynamics="system"``, and a point on the pole), as in ``bench_multibody.py``
(``--all``: also its acrobot and 3-link chain).

    python benchmarks/bench_autodiff.py [--repeat R] [--no-before] [--all] [--phases] [--tolerances]
        [--json PATH]
"""

import argparse
import contextlib
import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

if __package__ in (None, ""):  # run as a script: the repository root holds tests/ and benchmarks/
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.bench_nonlinear import ClosedLoop, _Gain  # noqa: E402
from drake_stableinv.inversion import evaluation  # noqa: E402
from drake_stableinv.multibody import PointOutput  # noqa: E402
from drake_stableinv.trajectories import Cycloidal  # noqa: E402
from tests.inversion.multibody_systems import (  # noqa: E402
    ACROBOT_URL,
    CART_POLE_URL,
    LoadChain,
    LoadPlant,
    LqrReplay,
    Problem,
)
from tests.systems import CartPole, CartPoleParams, NumericCartPole  # noqa: E402

# ------------------------------------------------------------------------------------------
# the fallback's evaluation functions before (commit 51285e7), for the side-by-side timing
# ------------------------------------------------------------------------------------------


def _BeforeADLinearize(self, x, u, with_x):
    if not with_x:
        return self._FloatAffine(x, u)
    n, m = self.state_size, self.num_inputs
    K = x.shape[1]
    nd = n + m
    ctx = self._ctx_ad
    port = self._ad.get_input_port(self._u_index)
    xdot_ad = self._ad.AllocateTimeDerivatives()
    X = InitializeAutoDiff(np.asarray(x, dtype=float).T.reshape(-1, 1),
                           np.tile(np.eye(n, nd), (K, 1))).reshape(K, n)
    U = InitializeAutoDiff(np.asarray(u, dtype=float).T.reshape(-1, 1),
                           np.tile(np.eye(m, nd, n), (K, 1))).reshape(K, m)
    out = np.empty((K, n), dtype=object)
    for k in range(K):
        ctx.SetContinuousState(X[k])
        port.FixValue(ctx, U[k])
        self._ad.CalcTimeDerivatives(ctx, xdot_ad)
        out[k] = xdot_ad.CopyToVector()
    flat = out.reshape(-1, 1)
    F = ExtractValue(flat).reshape(K, n).T.copy()
    grad = ExtractGradient(flat).reshape(K, n, nd)
    return F, grad[:, :, :n].copy(), grad[:, :, n:].copy()


def _BeforeFloatAffine(self, x, u):
    n, m = self.state_size, self.num_inputs
    K = x.shape[1]
    system, ev = self.system, self._eval
    ctx, port, xdot = ev.context, ev._u_port, system.AllocateTimeDerivatives()
    x = np.ascontiguousarray(np.asarray(x, dtype=float).T)
    u = np.asarray(u, dtype=float)
    s = 1.0 + np.abs(u)
    U = np.repeat(u.T[None], m + 1, axis=0)
    for j in range(m):
        U[j + 1, :, j] += s[j]
    out = np.empty((K, m + 1, n))
    for k in range(K):
        ctx.SetContinuousState(x[k])
        for j in range(m + 1):
            port.FixValue(ctx, U[j, k])
            system.CalcTimeDerivatives(ctx, xdot)
            out[k, j] = xdot.CopyToVector()
    F = out[:, 0].T.copy()
    G = (out[:, 1:] - out[:, :1]).transpose(0, 2, 1) / s.T[:, None, :]
    return F, None, G


def _BeforePerSampleDerivatives(self, x, u):
    out = np.empty_like(np.asarray(x, dtype=float))
    xdot = self.system.AllocateTimeDerivatives()
    for k in range(x.shape[1]):
        self.system.CalcTimeDerivatives(self._SetSample(x[:, k], u[:, k]), xdot)
        out[:, k] = xdot.CopyToVector()
    return out


def _BeforeTerms(self, q, v, derivs):
    if self.fast_path == "symbolic":
        return self._SymbolicTerms(q, v, derivs)
    if self.fast_path == "hooks":
        return self._HookTerms(q, v, derivs)
    if derivs and self._multibody and q.shape[1] > evaluation._FEW_SAMPLES:
        return self._DifferenceTerms(q, v)
    return self._AutoDiffTerms(q, v, derivs)


@contextlib.contextmanager
def Before():
    """The fallback's evaluation functions as they were before, patched in."""
    lin, ev, terms = evaluation._SystemLinearizer, evaluation.DrakeEvaluator, evaluation._MechanicalTerms
    saved = (lin._ADLinearize, lin._FloatAffine, ev.PerSampleDerivatives, terms.Terms)
    (lin._ADLinearize, lin._FloatAffine, ev.PerSampleDerivatives, terms.Terms) = (
        _BeforeADLinearize, _BeforeFloatAffine, _BeforePerSampleDerivatives, _BeforeTerms)
    try:
        yield
    finally:
        lin._ADLinearize, lin._FloatAffine, ev.PerSampleDerivatives, terms.Terms = saved


# ------------------------------------------------------------------------------------------
# counting the plant calls
# ------------------------------------------------------------------------------------------


@contextlib.contextmanager
def Counted():
    """Count the model evaluations inside the block (float or AutoDiffXd, per sample): a
    ``CalcTimeDerivatives`` of the system (also those of the checks and the verification through
    the system), or ``M`` and ``c`` of a mechanical model, or ``c`` alone; yields a dict
    ``{"calls": n}``."""
    box = {"calls": 0}
    lin, terms = evaluation._SystemLinearizer, evaluation._MechanicalTerms
    names = ("_FloatAffine", "_ADJacobians", "_ADLinearize")
    saved = {name: getattr(lin, name) for name in names}
    saved_terms = (terms._AutoDiffTerms, terms._DifferenceTerms)
    ev = evaluation.DrakeEvaluator
    saved_checks = ev.PerSampleDerivatives
    before = saved["_ADLinearize"] is _BeforeADLinearize

    def checks(self, x, u):
        box["calls"] += x.shape[1]
        return saved_checks(self, x, u)

    def float_affine(self, x, u):
        box["calls"] += x.shape[1] * (1 + self.num_inputs)
        return saved["_FloatAffine"](self, x, u)

    def ad_jacobians(self, x, u):
        box["calls"] += x.shape[1]
        return saved["_ADJacobians"](self, x, u)

    def ad_before(self, x, u, with_x):
        box["calls"] += x.shape[1] if with_x else 0
        return saved["_ADLinearize"](self, x, u, with_x)

    def terms_ad(self, q, v, derivs):
        box["calls"] += q.shape[1]
        return saved_terms[0](self, q, v, derivs)

    def differences(self, q, v):
        box["calls"] += 2 * q.shape[0] * q.shape[1]  # the c alone for dc/dv
        return saved_terms[1](self, q, v)

    lin._FloatAffine = float_affine
    if before:
        lin._ADLinearize = ad_before
    else:
        lin._ADJacobians = ad_jacobians
    terms._AutoDiffTerms, terms._DifferenceTerms = terms_ad, differences
    ev.PerSampleDerivatives = checks
    try:
        yield box
    finally:
        for name, fn in saved.items():
            setattr(lin, name, fn)
        terms._AutoDiffTerms, terms._DifferenceTerms = saved_terms
        ev.PerSampleDerivatives = saved_checks


#: Phases of an inverse by the function on the call stack (the innermost one named wins).
_PHASES = (("VerifySystemInverse", "verification"), ("_IndependentChecks", "checks"),
           ("_CheckNodes", "checks"), ("_JoinTails", "tails"), ("_SolveWithTails", "tails"),
           ("_Errors", "mesh error estimates"), ("_FindEquilibrium", "equilibria"),
           ("_Newton", "Newton"))


def _Phase():
    names = [f.name for f in traceback.extract_stack()]
    for name in reversed(names):
        for fn, phase in _PHASES:
            if name == fn:
                return phase
    return "set-up"


@contextlib.contextmanager
def Phases():
    """Plant calls per phase of the inverse inside the block (the system path of the fallback):
    yields a dict ``{phase: {"values": calls, "jacobians": calls, "checks": calls}}`` (values:
    ``1 + m`` float calls at a values-only sample; jacobians: one AutoDiffXd call at a sample
    with ``A``; checks: one float call per sample of ``PerSampleDerivatives``)."""
    box = {}
    lin, ev = evaluation._SystemLinearizer, evaluation.DrakeEvaluator
    saved = (lin._FloatAffine, lin._ADJacobians, ev.PerSampleDerivatives)

    def add(kind, calls):
        entry = box.setdefault(_Phase(), {"values": 0, "jacobians": 0, "checks": 0})
        entry[kind] += calls

    def float_affine(self, x, u):
        add("values", x.shape[1] * (1 + self.num_inputs))
        return saved[0](self, x, u)

    def ad_jacobians(self, x, u):
        add("jacobians", x.shape[1])
        return saved[1](self, x, u)

    def per_sample(self, x, u):
        add("checks", x.shape[1])
        return saved[2](self, x, u)

    lin._FloatAffine, lin._ADJacobians, ev.PerSampleDerivatives = (
        float_affine, ad_jacobians, per_sample)
    try:
        yield box
    finally:
        lin._FloatAffine, lin._ADJacobians, ev.PerSampleDerivatives = saved


# ------------------------------------------------------------------------------------------
# cases and measurement
# ------------------------------------------------------------------------------------------


def _PythonCartPole():
    """``(system, context, reference, simulate)`` of the Python cart-pole (no batch hooks)."""
    plant = CartPole(CartPoleParams(), False)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, np.zeros(1))
    gain = _Gain(plant, ctx)

    def simulate(result):
        loop = ClosedLoop(CartPole(CartPoleParams(), False), result, gain)
        wall = loop.Simulate()
        return wall, loop._sim.get_integrator().get_num_derivative_evaluations()

    return plant, ctx, Cycloidal(0.0, 1.5, [0.0], [1.0]), simulate, {}


def _NumericCartPole():
    """The same cart-pole as Python code without a symbolic form (``NumericCartPole``): its
    "auto" is the fallback, whose result is then checked through the plant one sample at a time
    (the fast-path column: the symbolic ``CartPole``'s inverse)."""
    plant = NumericCartPole()
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, np.zeros(1))
    gain = _Gain(plant, ctx)
    twin = CartPole(CartPoleParams(), False)
    twin_ctx = twin.CreateDefaultContext()
    twin.get_input_port(0).FixValue(twin_ctx, np.zeros(1))

    def simulate(result):
        loop = ClosedLoop(NumericCartPole(), result, gain)
        wall = loop.Simulate()
        return wall, loop._sim.get_integrator().get_num_derivative_evaluations()

    return plant, ctx, Cycloidal(0.0, 1.5, [0.0], [1.0]), simulate, {}, (twin, twin_ctx)


def _Multibody(load, outputs, positions, ref, options=None):
    def make():
        return Problem(load, outputs, positions)

    def case():
        diagram, _, ctx = make()

        def simulate(result):
            return LqrReplay(make, result, extra=0.0)[1], None

        return diagram, ctx, ref, simulate, options or {}

    return case


def _Cart():
    return LoadPlant(CART_POLE_URL)


_CART_REF = Cycloidal(0.0, 2.0, [0.0], [0.5])
CASES = {
    "cart-pole (Python LeafSystem)": _PythonCartPole,
    "cart-pole (Python LeafSystem, no symbolic form)": _NumericCartPole,
    "cart-pole SDF (cart x)": _Multibody(_Cart, ["CartSlider"], {"PolePin": np.pi}, _CART_REF),
    "cart-pole SDF (cart x), Diagram as a system": _Multibody(
        _Cart, ["CartSlider"], {"PolePin": np.pi}, _CART_REF, {"reference_dynamics": "system"}),
    "cart-pole SDF (point on the pole)": _Multibody(
        _Cart, [PointOutput("Pole", "x", (0.0, 0.0, 0.25))], {"PolePin": np.pi}, _CART_REF),
}
#: With ``--all``: the slower simulations of bench_multibody.py's other models.
MORE = {
    "acrobot URDF (shoulder)": _Multibody(lambda: LoadPlant(ACROBOT_URL), ["shoulder"],
                                          {"shoulder": np.pi},
                                          Cycloidal(0.0, 2.0, [np.pi], [np.pi + 0.3])),
    "3-link chain (joints 1, 2)": _Multibody(LoadChain, ["joint1", "joint2"], {"joint0": np.pi},
                                             Cycloidal(0.0, 2.0, [0.0, 0.0], [0.2, -0.1])),
}


def _Best(fn, repeat):
    best, value = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t)
    return best, value


def Measure(case, repeat, before):
    """One row (dict) of a case; the timed calls of before and after interleaved (the load of a
    shared machine drifts), each the best of ``repeat``."""
    system, ctx, ref, simulate, options, *twin = case()

    def inverse(fast_path="none"):
        if twin and fast_path != "none":  # the same plant with a symbolic form
            return dsi.ComputeStableInverse(twin[0][0], ref, context=twin[0][1], **options)
        return dsi.ComputeStableInverse(system, ref, context=ctx, fast_path=fast_path, **options)

    fast = inverse("auto")
    inverse()  # the first call (set-up, reused by the later ones)
    with Counted() as count:
        after = inverse()
    with Phases() as phases:
        inverse()
    row = {"samples": int(after.times.size), "iterations": int(after.iterations),
           "fast_path": after.info["fast_path"], "plant_calls_after": count["calls"],
           "u_difference_to_fast_path": float(np.abs(
               after.u_d.vector_values(after.times) - fast.u_d.vector_values(after.times)).max()),
           "error_estimate": float(after.info["verification"]["error_estimate"]),
           "error_bound": float(after.info["verification"]["bound"]),
           "verification_model": after.info["verification"]["model"], "phases": phases}
    if before:
        with Before():
            with Counted() as count:
                old = inverse()
        row["plant_calls_before"] = count["calls"]
        row["u_difference_before_after"] = float(np.abs(
            old.u_d.vector_values(after.times) - after.u_d.vector_values(after.times)).max())
    times = {"after": [], "before": [], "fast": [], "simulation": []}
    evaluations = None
    for _ in range(repeat):
        times["simulation"].append(simulate(fast)[0])
        times["after"].append(_Best(inverse, 1)[0])
        if before:
            with Before():
                times["before"].append(_Best(inverse, 1)[0])
        times["fast"].append(_Best(lambda: inverse("auto"), 1)[0])
        wall, evaluations = simulate(fast)
        times["simulation"].append(wall)
    row["simulation_s"] = min(times["simulation"])
    row["simulation_derivative_evaluations"] = evaluations
    row["inverse_after_s"] = min(times["after"])
    row["fast_path_s"] = min(times["fast"])
    if before:
        row["inverse_before_s"] = min(times["before"])
    for key in ("after", "before"):
        if f"inverse_{key}_s" in row:
            row[f"ratio_{key}"] = row[f"inverse_{key}_s"] / row["simulation_s"]
    row["ratio_fast_path"] = row["fast_path_s"] / row["simulation_s"]
    return row


def ToleranceSweep(repeat, tolerances=(1e-8, 1e-6, 1e-4, 1e-2)):
    """Rows ``{tolerance: {...}}`` of the default call ``ComputeStableInverse(plant, ref,
    context=..., output_port_index="y", tolerance=tol)`` on the cart-pole without a symbolic form
    (the fallback) against one closed-loop simulation (runge_kutta3 at accuracy 1e-6), timed
    interleaved, each the best of ``repeat``."""
    system, ctx, ref, simulate, _, _ = _NumericCartPole()
    result = dsi.ComputeStableInverse(system, ref, context=ctx)
    sims, rows = [simulate(result)[0]], {}
    for tol in tolerances:
        def inverse(tol=tol):
            return dsi.ComputeStableInverse(system, ref, context=ctx, output_port_index="y",
                                            tolerance=tol)
        inverse()
        with Counted() as count:
            r = inverse()
        best = np.inf
        for _ in range(repeat):
            best = min(best, _Best(inverse, 1)[0])
            sims.append(simulate(result)[0])
        rows[tol] = {"samples": int(r.times.size), "plant_calls": count["calls"],
                     "inverse_s": best,
                     "error_estimate": float(r.info["verification"]["error_estimate"])}
    for row in rows.values():
        row["simulation_s"] = min(sims)
        row["ratio"] = row["inverse_s"] / row["simulation_s"]
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per point (best)")
    parser.add_argument("--no-before", action="store_true",
                        help="skip the evaluation functions as they were before")
    parser.add_argument("--all", action="store_true",
                        help="also the acrobot and the 3-link chain (slow simulations)")
    parser.add_argument("--phases", action="store_true",
                        help="print the plant calls per phase of the inverse (system path)")
    parser.add_argument("--tolerances", action="store_true",
                        help="also the default call with tolerance 1e-8 .. 1e-2 on the cart-pole "
                             "without a symbolic form")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    head = ("| case | N | it | model evaluations before / after (simulation) | inverse before / after "
            "[s] | one simulation [s] | ratio before / after (fast path) | max du_d to fast path |")
    print(head)
    print("|" + "---|" * 8)
    rows = {}
    for name, case in {**CASES, **(MORE if args.all else {})}.items():
        r = Measure(case, args.repeat, not args.no_before)
        rows[name] = r
        sim_calls = r["simulation_derivative_evaluations"]
        print(f"| {name} | {r['samples']} | {r['iterations']} | "
              f"{r.get('plant_calls_before', '-')} / {r['plant_calls_after']} "
              f"({sim_calls if sim_calls is not None else '-'}) | "
              f"{r.get('inverse_before_s', float('nan')):.3f} / {r['inverse_after_s']:.3f} | "
              f"{r['simulation_s']:.3f} | {r.get('ratio_before', float('nan')):.2f} / "
              f"{r['ratio_after']:.2f} ({r['ratio_fast_path']:.2f}) | "
              f"{r['u_difference_to_fast_path']:.1e} |", flush=True)
    if args.phases:
        print("\nplant calls per phase (after; values = 1 + m float calls per sample, jacobians "
              "= one AutoDiffXd call, checks = one float call):")
        for name, r in rows.items():
            parts = [f"{phase} {c['values']} + {c['jacobians']} + {c['checks']}"
                     for phase, c in r["phases"].items() if any(c.values())]
            print(f"- {name}: " + ("; ".join(parts) or "none (mechanical terms only)"))
    if args.tolerances:
        sweep = ToleranceSweep(args.repeat)
        print("\ndefault call with a tolerance, cart-pole without a symbolic form (fallback):")
        print("| tolerance | N | plant calls | estimated error | inverse [s] | one simulation [s] "
              "| ratio |")
        print("|" + "---|" * 7)
        for tol, r in sweep.items():
            print(f"| {tol:g} | {r['samples']} | {r['plant_calls']} | {r['error_estimate']:.1e} | "
                  f"{r['inverse_s']:.4f} | {r['simulation_s']:.4f} | {r['ratio']:.2f} |")
        rows["tolerance_sweep"] = {f"{tol:g}": r for tol, r in sweep.items()}
    met = all(r["ratio_after"] <= 1.0 for r in rows.values() if "ratio_after" in r)
    print(f"goal fallback inverse <= one simulation: {'met' if met else 'NOT met'} "
          f"(load average {os.getloadavg()[0]:.2f})")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
