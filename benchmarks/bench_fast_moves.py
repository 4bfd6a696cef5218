"""Fast flexible-joint moves (Ch. 5 plant): exact tails against collocated ones and a fine grid.

For cycloidal moves of 0.1 rad from t = 1 s lasting ``tf - 1`` s, side by side on one window:
the default inverse (error-controlled grid, closed-form tails), the same with collocated tails,
and a uniform-grid inverse with collocated tails (``--fine`` s, the reference; where that
step is refused as too coarse, the collocated tails are the reference).  Printed per
inverse: samples, time, the a-posteriori estimate, and the largest error against the reference
of any state relative to that state's own range (and of ``u``).

    python benchmarks/bench_fast_moves.py [--tf 1.01 1.001] [--fine 2e-4]
"""

import argparse
import time

import numpy as np

import drake_stableinv as dsi
from drake_stableinv.chapters import ch5
from drake_stableinv.robots import FlexibleJointPlant


def _Solve(plant, context, ref, **options):
    tic = time.perf_counter()
    result = dsi.ComputeStableInverse(plant, ref, context=context, output_port_index="y",
                                      **options)
    return result, time.perf_counter() - tic


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tf", type=float, nargs="+", default=[1.01, 1.001])
    parser.add_argument("--fine", type=float, default=2e-4, help="reference time step [s]")
    args = parser.parse_args()
    plant = FlexibleJointPlant()
    context = ch5.MakeStartContext(plant, 0.0)
    for tf in args.tf:
        ref = dsi.Cycloidal(1.0, tf, [0.0], [0.1])
        exact, t_exact = _Solve(plant, context, ref)
        window = exact.window
        coll, t_coll = _Solve(plant, context, ref, method="sweep", tails="collocated",
                              window=window)
        print(f"move of {1e3 * (tf - 1):.3g} ms, window [{window[0]:.3f}, {window[1]:.3f}] s")
        rows = [("exact tails", exact, t_exact), ("collocated tails", coll, t_coll)]
        try:  # too coarse for the shortest moves: then the collocated tails are the reference
            fine, t_fine = _Solve(plant, context, ref, method="sweep", time_step=args.fine,
                                  mesh="uniform", tails="collocated", window=window)
            rows.append((f"uniform {args.fine:g} s", fine, t_fine))
        except (dsi.AccuracyError, ValueError) as err:
            print(f"  uniform {args.fine:g} s refused: {str(err)[:90]}...")
            fine = coll
        t = np.linspace(*window, 200001)
        xf, uf = fine.x_d.vector_values(t), fine.u_d.vector_values(t)
        for name, r, sec in rows:
            ex = np.abs(r.x_d.vector_values(t) - xf).max(axis=1) / np.ptp(xf, axis=1)
            eu = np.abs(r.u_d.vector_values(t) - uf).max(axis=1) / np.ptp(uf, axis=1)
            print(f"  {name:18s} {r.times.size:7d} samples {sec:6.2f} s  estimate "
                  f"{r.error_estimate:.2e}  x err {ex.max():.2e} (state {int(ex.argmax())})  "
                  f"u err {eu.max():.2e}")


if __name__ == "__main__":
    main()
