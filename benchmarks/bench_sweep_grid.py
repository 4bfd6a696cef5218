"""Per-call overhead of the sweep's band fill and the collocation grid (issue 17), before/after.

::

    python benchmarks/bench_sweep_grid.py [--robot flexible-joint|two-link ...] [--repeats K]

Side by side in one process (process CPU time, best of ``K``): the band storage of the sweep
matrix filled by the former Python loop over the columns of a block against the fancy-indexed
fill of :func:`drake_stableinv.inversion.sweep._SweepBand`; the collocation grid by the former
separate reference calls (nodes, each left limit, midpoints) against the one call of
:func:`drake_stableinv.inversion.collocation._GridOn`; and a whole ``ComputeStableInverse`` (the
default call at ``tolerance=1e-2`` and the uniform call at ``N/16`` samples) with the former
functions patched in against the current ones.  Each pair is also checked for bit-identical
results (``u_d``, ``x_d`` at the samples).
"""

import argparse
import functools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.bench_fixed_cost import _Best as _BestOf  # noqa: E402
from benchmarks.bench_fixed_cost import _Call, _Tolerance  # noqa: E402
from benchmarks.run import MakeRobot  # noqa: E402
from drake_stableinv.inversion import adaptive, collocation, sweep  # noqa: E402


def _OldSweepBand(Dm, Dp, C_s, C_u):
    """The band storage filled by a Python loop over ``j`` (the code before issue 17)."""
    K, d, _ = Dm.shape
    N = K + 1
    ns, nu = C_s.shape[0], C_u.shape[0]
    kl, ku = ns + d - 1, max(2 * d - 1 - ns, d - 1)
    rows = 2 * kl + ku + 1
    abT = np.zeros((N, d, rows))
    off = kl + ku
    for j in range(d):
        abT[:K, j, off + ns - j : off + ns - j + d] = Dm[:, :, j]
        abT[1:, j, off + ns - d - j : off + ns - j] = Dp[:, :, j]
        abT[0, j, off - j : off - j + ns] = C_s[:, j]
        abT[K, j, off + ns - j : off + ns - j + nu] = C_u[:, j]
    return abT.reshape(N * d, rows).T, kl, ku


def _OldGridOn(ref, times, seg, p):
    """The grid by separate reference calls (the code before issue 17)."""
    Yn = ref.Derivatives(times, p + 1)
    YL = Yn.copy()
    for b in seg[1:]:
        t = times[b]
        eps = 1e-11 * max(1.0, abs(t), ref.tf - ref.t0)
        YL[:, :, b] = ref.Derivatives(np.array([t - eps]), p + 1)[:, :, 0]
    diff = np.abs(YL[: p + 1] - Yn[: p + 1]).max(axis=(0, 1))
    left = np.nonzero(diff > 0.0)[0]
    left = left[left > 0]
    tc = 0.5 * (times[:-1] + times[1:])
    Yc = ref.Derivatives(tc, p)
    return collocation._Grid(times, np.diff(times), list(seg), Yn, YL, left, tc, Yc)


def _Best(f, repeats):
    """Best process CPU time [s] of ``repeats`` calls of ``f`` (after one warm-up)."""
    f()
    return _BestOf(f, repeats)


class _Patched:
    """Context manager: the former functions in place of the current ones."""

    def __enter__(self):
        self.saved = sweep._SweepBand, collocation._GridOn, adaptive._GridOn
        sweep._SweepBand, collocation._GridOn, adaptive._GridOn = (
            _OldSweepBand, _OldGridOn, _OldGridOn)

    def __exit__(self, *exc):
        sweep._SweepBand, collocation._GridOn, adaptive._GridOn = self.saved


def _Samples(r):
    """``(u_d, x_d)`` at the samples of a result."""
    t = np.asarray(r.times)
    return r.u_d.vector_values(t), r.x_d.vector_values(t)


def main(argv=None):
    """Print the table of before/after times (markdown) to stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", action="append", choices=["flexible-joint", "two-link"])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print("| case | before [ms] | after [ms] | before / after | bit-identical |")
    print("|---|---:|---:|---:|---|")
    for d, ns, N in [(2, 1, 330), (4, 2, 330), (2, 1, 5000)]:
        Dm, Dp = rng.standard_normal((2, N - 1, d, d))
        C_s, C_u = rng.standard_normal((ns, d)), rng.standard_normal((d - ns, d))
        blocks = (Dm, Dp, C_s, C_u)
        same = np.array_equal(_OldSweepBand(*blocks)[0], sweep._SweepBand(*blocks)[0])
        a = _Best(functools.partial(_OldSweepBand, *blocks), 10 * args.repeats)
        b = _Best(functools.partial(sweep._SweepBand, *blocks), 10 * args.repeats)
        print(f"| band fill d={d} N={N} | {a * 1e3:.4f} | {b * 1e3:.4f} | {a / b:.2f} | {same} |")
    for name in args.robot or ["flexible-joint", "two-link"]:
        robot = MakeRobot(name)
        probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                         output_port_index="y", method="auto", mesh="uniform")
        window = tuple(float(t) for t in probe.window)
        h = 16.0 * float(probe.info["time_step"])
        ref = robot.reference
        tol = _Tolerance(robot, window, h)
        times, seg = collocation._MakeTimeGrid(window, ref.breaks(), h)
        g0, g1 = _OldGridOn(ref, times, seg, 2), collocation._GridOn(ref, times, seg, 2)
        same = all(np.array_equal(getattr(g0, f), getattr(g1, f))
                   for f in ("Yn", "YL", "left", "tc", "Yc"))
        a = _Best(functools.partial(_OldGridOn, ref, times, seg, 2), 10 * args.repeats)
        b = _Best(functools.partial(collocation._GridOn, ref, times, seg, 2), 10 * args.repeats)
        print(f"| {name} grid N={times.size} | {a * 1e3:.4f} | {b * 1e3:.4f} | {a / b:.2f} "
              f"| {same} |")
        calls = {
            "default tol 1e-2": functools.partial(
                dsi.ComputeStableInverse, robot.plant, robot.reference, context=robot.context,
                output_port_index="y", tolerance=1e-2),
            f"uniform N/16 ({times.size})": functools.partial(_Call, robot, window, h, tol),
        }
        for label, call in calls.items():
            with _Patched():
                a = _Best(call, args.repeats)
                s0 = _Samples(call())
            b = _Best(call, args.repeats)
            s1 = _Samples(call())
            same = all(np.array_equal(u, v) for u, v in zip(s0, s1, strict=True))
            print(f"| {name} {label} | {a * 1e3:.3f} | {b * 1e3:.3f} | {a / b:.3f} | {same} |")


if __name__ == "__main__":
    main()
