"""Benchmark of the discrete-time stable inverse against a lifted (Toeplitz) least-squares inverse,
side by side at growing horizons.

The plant: ``G(s) = 6 (1 - s) / ((s + 2)(s + 3))`` behind a zero-order hold, ``T = 0.05`` s (a
discrete zero at 1.051 outside the unit circle), as Drake's ``DiscreteTimeApproximation``.  The
horizon grows with the duration of a cycloidal move of 1 (``N`` samples on the window that our
inverse picks for the tolerance 1e-8, plus 100 samples at rest after the move: a digital
controller holds the end).  On the same samples, the lifted inverse is what a user
would write: the ``N x N`` lower-triangular Toeplitz matrix of the Markov parameters
``C A^(i-j-1) B`` (the plant at rest at ``t_a``) and ``numpy.linalg.lstsq(G, y_d)``.  Both inputs
are replayed by the plant's own recursion from their start state and the largest output error at
the samples is reported, with the peak input, the largest difference of the two inputs up to
the hold (``|du| move``) and how far the lifted input ends from the rest input of the end
(``lifted end``: the internal state is then not at rest, and diverges after the window).  Times
are the best of 3 (1 for a lifted solve over 2 s, and in the ``--tiny`` smoke run).

Run: ``python benchmarks/bench_discrete.py [--quick | --tiny] [--json PATH]``.
"""

import argparse
import json
import time

import numpy as np
import scipy.linalg
import scipy.signal
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.primitives import LinearSystem

import drake_stableinv as dsi
from drake_stableinv.trajectories import Cycloidal

T = 0.05
HOLD = 100  # samples at rest after the move, on both inverses' window
SIZES = {"full": [500, 1000, 2000, 3000], "quick": [500, 1000, 2000], "tiny": [500, 600]}


def MakePlant():
    """The discrete plant (Drake's zero-order hold of the continuous one)."""
    A, B, C, D = scipy.signal.tf2ss([-6.0, 6.0], [1.0, 5.0, 6.0])
    return DiscreteTimeApproximation(LinearSystem(A, B, C, D), T)


def _Replay(plant, x0, U):
    """``y[0 .. K]`` of the plant's recursion from ``x0`` under ``U (1, K)``."""
    A, B, C = plant.A(), plant.B(), plant.C()
    x = np.asarray(x0, dtype=float).copy()
    y = np.empty(U.shape[1] + 1)
    for k in range(U.shape[1]):
        y[k] = (C @ x)[0]
        x = A @ x + B @ U[:, k]
    y[-1] = (C @ x)[0]
    return y


def LiftedInverse(plant, y_samples):
    """Least-squares inverse of the lifted system: ``u[0 .. N-1]`` for ``y[1 .. N]`` from rest
    (relative degree 1: the Toeplitz matrix is square, ``C B`` on its diagonal)."""
    A, B, C = plant.A(), plant.B(), plant.C()
    N = y_samples.size - 1
    markov = np.empty(N)
    v = B[:, 0].copy()
    for i in range(N):
        markov[i] = C[0] @ v
        v = A @ v
    G = scipy.linalg.toeplitz(markov, np.zeros(N))
    u, *_ = np.linalg.lstsq(G, y_samples[1:], rcond=None)
    return u[None, :]


def _Best(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def Measure(target_samples, repeats=3):
    """One horizon: our inverse and the lifted one on the same samples (best of ``repeats``)."""
    plant = MakePlant()
    zd = dsi.AnalyzeZeroDynamics(plant)
    pre, post = zd.preview_time(1e-8)
    duration = max(1.0, target_samples * T - pre - post - (HOLD + 2) * T)
    ref = Cycloidal(0.0, duration, [0.0], [1.0])
    probe = dsi.ComputeStableInverse(plant, ref)
    window = (probe.window[0], probe.window[1] + HOLD * T)
    t_ours, ours = _Best(lambda: dsi.ComputeStableInverse(plant, ref, window=window), repeats)
    y_d = ours.y_samples[0]
    y_ours = _Replay(plant, ours.x_samples[:, 0], ours.u_samples)[:-1]
    err_ours = float(np.max(np.abs(y_ours - y_d)))
    t_lifted, u_lifted = _Best(lambda: LiftedInverse(plant, y_d), 1)
    if t_lifted < 2.0 and repeats > 1:
        t_lifted = min(t_lifted, _Best(lambda: LiftedInverse(plant, y_d), repeats - 1)[0])
    y_lifted = _Replay(plant, np.zeros(2), u_lifted)
    err_lifted = float(np.max(np.abs(y_lifted[1:] - y_d[1:])))
    return {"N": int(ours.times.size), "move_s": duration, "ours_s": t_ours,
            "lifted_s": t_lifted, "lifted_over_ours": t_lifted / t_ours,
            "ours_max_error": err_ours, "lifted_max_error": err_lifted,
            "ours_peak_u": float(np.max(np.abs(ours.u_samples))),
            "lifted_peak_u": float(np.max(np.abs(u_lifted))),
            "u_difference_to_hold": float(np.max(np.abs(u_lifted - ours.u_samples[:, :-1])[
                :, :-HOLD])),
            "lifted_end_deviation": float(abs(u_lifted[0, -1] - ours.u_samples[0, -1]))}


def _Exponent(rows, key):
    n = np.array([r["N"] for r in rows], dtype=float)
    t = np.array([r[key] for r in rows])
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="N = 500, 1000, 2000")
    size.add_argument("--tiny", action="store_true", help="N = 500, 600 (a smoke test)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    rows = [Measure(n, repeats=1 if mode == "tiny" else 3) for n in SIZES[mode]]
    print(f"{'N':>6} {'ours [s]':>9} {'lifted [s]':>11} {'lifted/ours':>12} {'ours err':>9} "
          f"{'lifted err':>10} {'ours |u|':>9} {'lifted |u|':>10} {'|du| move':>9} "
          f"{'lifted end':>10}")
    for r in rows:
        print(f"{r['N']:>6d} {r['ours_s']:>9.4f} {r['lifted_s']:>11.4f} "
              f"{r['lifted_over_ours']:>12.1f} {r['ours_max_error']:>9.1e} "
              f"{r['lifted_max_error']:>10.1e} {r['ours_peak_u']:>9.3g} {r['lifted_peak_u']:>10.3g} "
              f"{r['u_difference_to_hold']:>9.1e} {r['lifted_end_deviation']:>10.3g}")
    exponents = {"ours": _Exponent(rows, "ours_s"), "lifted": _Exponent(rows, "lifted_s")}
    print(f"scaling exponent (time ~ N^p): ours {exponents['ours']:.2f}, lifted "
          f"{exponents['lifted']:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"cases": rows, "scaling_exponent": exponents, "mode": mode,
                       "sample_period": T}, f, indent=2)


if __name__ == "__main__":
    main()
