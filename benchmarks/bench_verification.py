"""Cost and calibration of the a-posteriori check of an inverse (drake_stableinv.inversion.verification).

    python benchmarks/bench_verification.py [--json PATH] [--quick]

For the flexible joint (Ch. 5, sweep), the two-link arm (Ch. 6, sweep at the chapter's 5 ms) and
the README's linear example (linear), side by side in one process:

- cost: the inverse's wall time (best of 3, the check included) and the check's own (best of 3 of
  the check alone on the returned result), and their ratio;
- calibration: at the default step and at coarser ones, the error estimate against the open-loop
  replay of ``u_d`` through the plant from ``x_d(t_a)`` (``runge_kutta5`` at 1e-10, max output
  error on a 5 ms grid, relative to the move), and their ratio (tolerance 1e-6, so that the
  coarse steps are not refused: bound 1e-3).

The ratios are what to compare (the machine's load changes the absolute times).
"""

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import drake_stableinv as dsi  # noqa: E402
from drake_stableinv.chapters import ch5, ch6  # noqa: E402
from drake_stableinv.inversion.analysis import SelectPorts  # noqa: E402
from drake_stableinv.inversion.verification import (  # noqa: E402
    VerifyLinearInverse,
    VerifySystemInverse,
)
from drake_stableinv.robots.flexible_arm import FlexibleArm  # noqa: E402
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant, ThesisReference  # noqa: E402


def _Cases():
    from pydrake.systems.primitives import LinearSystem

    A = np.array([[0, 1, 0], [0, 0, 1], [-6, -11, -6]], dtype=float)
    B = np.array([[0], [0], [1]], dtype=float)
    C = np.array([[1, -1, 0]], dtype=float)

    def linear():
        return LinearSystem(A, B, C, np.zeros((1, 1)))

    arm = ch6.Options().params.ToArmParams()
    tl_ref = ch6.DefaultReference()
    return [
        ("flexible-joint", FlexibleJointPlant, lambda p: ch5.MakeStartContext(p, 0.0),
         ThesisReference(), None, "y"),
        ("two-link", lambda: FlexibleArm(arm), lambda p: ch6.MakeStartContext(p, tl_ref.y0),
         tl_ref, ch6.INVERSE_TIME_STEP, "y"),
        ("linear example", linear, lambda p: None, dsi.Cycloidal(0.0, 1.0, [0.0], [1.0]), None,
         None),
    ]


def _Best(f, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        tic = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - tic)
    return best, out


def _Replay(make, result):
    d, loggers = dsi.MakeFeedforwardDiagram(make(), result, log_period=5e-3)
    t_a, t_b = result.window
    log = dsi.SimulateDiagram(d, loggers, start_time=t_a, end_time=t_b,
                              initial_state=result.x_d.value(t_a).ravel(), accuracy=1e-10,
                              integrator="runge_kutta5", max_step=0.01)
    ref = result.reference
    err = np.abs(log.data["y"] - ref.value(log.times)).max()
    return float(err / np.abs(np.asarray(ref.yf) - np.asarray(ref.y0)).max())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="write the measurements")
    parser.add_argument("--quick", action="store_true", help="best of 1, two step factors")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else 3
    factors = (1, 4) if args.quick else (1, 2, 4, 8)
    rows = []
    print(f"load: {os.getloadavg()[0]:.2f} (1 min)")
    print(f"{'case':16s} {'N':>7s} {'inverse [s]':>12s} {'check [s]':>10s} {'ratio':>7s}")
    for name, make, context_of, ref, step, y in _Cases():
        plant = make()
        context = context_of(plant)
        probe = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index=y,
                                         time_step=step)
        h0 = float(probe.info["time_step"])
        u_port, y_port = SelectPorts(plant, None, y)

        def check(res, plant=plant, context=context, u_port=u_port, y_port=y_port):
            if res.method == "linear":
                return VerifyLinearInverse(res, res.zero_dynamics.linearization, 1e-8)
            return VerifySystemInverse(res, plant, context, u_port, y_port, 1e-8)

        t_inv, res = _Best(lambda plant=plant, context=context, ref=ref, h0=h0, y=y:
                           dsi.ComputeStableInverse(plant, ref, context=context,
                                                    output_port_index=y, time_step=h0), repeats)
        t_check, _ = _Best(lambda res=res, check=check: check(res), repeats)
        print(f"{name:16s} {res.times.size:7d} {t_inv:12.3f} {t_check:10.4f} "
              f"{t_check / t_inv:7.3f}")
        cal = []
        for f in factors:
            try:
                r = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index=y,
                                             time_step=h0 * f, tolerance=1e-6)
            except dsi.StableInversionError as err:
                cal.append({"factor": f, "error": f"{type(err).__name__}"})
                continue
            replay = _Replay(make, r)
            cal.append({"factor": f, "time_step": h0 * f, "N": int(r.times.size),
                        "estimate": r.error_estimate, "replay": replay,
                        "ratio": r.error_estimate / replay if replay > 0 else None})
        for c in cal:
            if "error" in c:
                print(f"    step x{c['factor']}: {c['error']}")
            else:
                print(f"    step x{c['factor']} ({c['time_step']:.3g} s, N = {c['N']}): estimate "
                      f"{c['estimate']:.3g}, replay {c['replay']:.3g}, ratio {c['ratio']:.3g}")
        rows.append({"case": name, "N": int(res.times.size), "inverse_s": t_inv,
                     "check_s": t_check, "check_over_inverse": t_check / t_inv,
                     "calibration": cal})
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"cases": rows, "load_1min": os.getloadavg()[0]}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
