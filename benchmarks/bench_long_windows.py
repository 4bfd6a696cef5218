"""Benchmark: long windows and a large model, the three-link flexible arm (issue 21).

The arm of ``robots.flexible_arm.ThreeLinkArmParams`` (two modes per link, 18 states, parameters
in the range of Table 6.1) moves its three tip angles from ``(0, pi/2, 0)`` by ``(0.5, -0.5,
0.5)`` rad in 1.5 s (``tests.systems.THREE_LINK_MOVE``).  Its zero dynamics has a lightly damped
stable pair: at the default tolerance the window is hundreds of seconds long.  Measured side by
side in one run:

- the stable inverse (``ComputeStableInverse`` defaults: error-controlled grid, closed-form tails)
  at the tolerances 1e-3 .. 1e-8: wall and CPU time (the first call of the plant object, which compiles its
  equations, is a separate warm-up), samples, collocated span, and the samples the 1e-8 result
  predicts for each tolerance (``info["tolerance_table"]``);
- one closed-loop simulation of the window of the default inverse: Approach II with a gentle LQR
  on the linearization at the start (``Q = I``, ``R = 10 I``), ``runge_kutta3`` at accuracy 1e-6,
  output logged at 100 Hz, from ``x_d(t_a)``; its largest tip-angle error is the replay error;
- with ``--hp``: the hp collocation (``discretization="hp"``, :mod:`drake_stableinv.inversion.spectral`)
  at the same tolerances: its collocation nodes, output samples, time, a-posteriori estimate, the
  largest difference of its ``(x_d, u_d)`` from the Hermite-Simpson inverse (relative to each
  state's and input's excursion, on 20,000 points of the shorter collocated span plus the
  tails), the closed-loop replay from its ``x_d(t_a)`` at each tolerance (``--hp-replay``), and
  the fitted laws of both engines' nodes against ``log(1/tol)`` and ``1/tol``;
- optionally (``--uniform TOL``) the engine with the uniform default step and collocated tails
  (``mesh="uniform", tails="collocated"``), as before issue 21, at that tolerance (at 1e-8 it
  needs about 10 GB of memory and minutes).

::

    python benchmarks/bench_long_windows.py [--tolerances 1e-3 ... 1e-8] [--repeat N]
                                            [--no-simulation] [--uniform TOL] [--hp]
                                            [--hp-replay] [--json PATH|-]

The goals (issue 21): the default inverse costs at most 0.2 of the simulation (both the wall and
the CPU ratio; the CPU ratio is the one less disturbed by other load), the replay tracks to 1e-6
rad, and the samples grow slowly with the accuracy, not with the window.
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drake_stableinv.control.approaches import MakeApproachIIDiagram  # noqa: E402
from drake_stableinv.inversion import ComputeStableInverse  # noqa: E402
from drake_stableinv.inversion.analysis import LinearizeAt, SelectPorts  # noqa: E402
from drake_stableinv.robots.flexible_arm import FlexibleArm, ThreeLinkArmParams  # noqa: E402
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram  # noqa: E402
from tests.systems import THREE_LINK_MOVE, ThreeLinkStartContext  # noqa: E402

TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
RATIO_GOAL = 0.2
REPLAY_GOAL = 1e-6


def LqrGain(plant, context):
    """A gentle LQR gain ``(3, 18)`` on the linearization at ``context``."""
    u_port, y_port = SelectPorts(plant, None, "y")
    lin = LinearizeAt(plant, context, u_port, y_port)
    A, B = lin.A, lin.B
    Q, R = np.eye(A.shape[0]), 10.0 * np.eye(B.shape[1])
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def Inverse(plant, context, tol, **options):
    """``(result, (wall seconds, CPU seconds))`` of one inverse."""
    tic, cpu = time.perf_counter(), time.process_time()
    result = ComputeStableInverse(plant, THREE_LINK_MOVE, context=context,
                                  output_port_index="y", tolerance=tol, **options)
    return result, (time.perf_counter() - tic, time.process_time() - cpu)


def Where(result):
    """Collocation nodes before, in and after the move: ``{"pre", "move", "post"}`` (the
    Hermite-Simpson nodes are the samples in the collocated window; the hp nodes follow from its
    intervals and degrees)."""
    t0, tf = THREE_LINK_MOVE.t0, THREE_LINK_MOVE.tf
    mesh = result.info["mesh"]
    if mesh["kind"] == "hp":
        b, p = np.array(mesh["breaks"]), np.array(mesh["degrees"])
        mid = 0.5 * (b[:-1] + b[1:])
        return {"pre": int(p[mid < t0].sum()), "move": int(p[(mid >= t0) & (mid <= tf)].sum()),
                "post": int(p[mid > tf].sum())}
    lo, hi = result.info["collocated_window"]
    t = np.asarray(result.times)
    t = t[(t >= lo) & (t <= hi)]
    return {"pre": int(np.sum(t < t0)), "move": int(np.sum((t >= t0) & (t <= tf))),
            "post": int(np.sum(t > tf))}


def Record(result, seconds):
    """The benchmark record of one inverse (``seconds``: wall and CPU)."""
    info = result.info
    return {"seconds": seconds[0], "cpu_seconds": seconds[1], "samples": int(result.times.size),
            "collocation_nodes": int(info["mesh"]["nodes"]), "iterations": int(result.iterations),
            "window": [float(v) for v in result.window],
            "collocated_window": [float(v) for v in info["collocated_window"]],
            "mesh": info["mesh"], "tails": info["tails"], "nodes_by_part": Where(result)}


def Simulate(plant_params, result, K):
    """``((wall, CPU) seconds, max tip error [rad])`` of the closed-loop replay over the
    window."""
    td = MakeApproachIIDiagram(FlexibleArm(plant_params), K, result, output_port="y",
                               log_period=0.01)
    t_a, t_b = result.window
    tic, cpu = time.perf_counter(), time.process_time()
    log = SimulateDiagram(td.diagram, td.loggers, start_time=t_a, end_time=t_b,
                          initial_state=np.asarray(result.x_d.value(t_a)).ravel(),
                          accuracy=1e-6, integrator="runge_kutta3", max_step=0.1)
    seconds = (time.perf_counter() - tic, time.process_time() - cpu)
    err = MaxTrackingError(log.times, log.data["y"], result.reference, t_a)
    return seconds, float(max(err))


def Difference(a, b):
    """The largest difference of two inverses' ``(x_d, u_d)``, each component relative to its
    excursion in ``b``, on points spread over the common window (denser in the move)."""
    lo, hi = max(a.window[0], b.window[0]), min(a.window[1], b.window[1])
    t0, tf = THREE_LINK_MOVE.t0, THREE_LINK_MOVE.tf
    t = np.unique(np.concatenate([np.linspace(lo, hi, 20000), np.linspace(t0, tf, 3000),
                                  np.linspace(tf, min(hi, tf + 10.0), 3000)]))
    out = 0.0
    for name in ("x_d", "u_d"):
        va = np.asarray(getattr(a, name).vector_values(t))
        vb = np.asarray(getattr(b, name).vector_values(t))
        span = np.maximum(vb.max(axis=1) - vb.min(axis=1), 1e-12)
        span = np.maximum(span, 1e-6 * span.max())
        out = max(out, float((np.abs(va - vb).max(axis=1) / span).max()))
    return out


def Fit(tolerances, counts):
    """Exponents of ``counts`` against ``log(1/tol)`` and ``1/tol`` (log-log least squares)."""
    logs = [math.log(1.0 / t) for t in tolerances]
    return {"exponent_in_log_1_over_tol": float(np.polyfit(np.log(logs), np.log(counts), 1)[0]),
            "exponent_in_1_over_tol": float(np.polyfit(np.log(1.0 / np.array(tolerances)),
                                                       np.log(counts), 1)[0])}


def MeasureHP(plant, params, context, tolerances, hs_results, K, replay, repeat=1):
    """The hp rows (module docstring), next to the Hermite-Simpson ones."""
    rows = {}
    for tol in tolerances:
        best = None
        for _ in range(repeat):
            result, seconds = Inverse(plant, context, tol, discretization="hp")
            if best is None or seconds[1] < best[1][1]:
                best = (result, seconds)
        result, seconds = best
        mesh = result.info["mesh"]
        row = {"seconds": seconds[0], "cpu_seconds": seconds[1],
               "collocation_nodes": int(mesh["nodes"]), "samples": int(result.times.size),
               "intervals": int(mesh["intervals"]),
               "degrees": [int(mesh["min_degree"]), int(mesh["max_degree"])],
               "iterations": int(result.iterations), "estimated_error": mesh["estimated_error"],
               "a_posteriori_estimate": float(result.error_estimate),
               "window": [float(v) for v in result.window],
               "collocated_window": [float(v) for v in result.info["collocated_window"]],
               "difference_from_hermite_simpson": Difference(result, hs_results[tol]),
               "nodes_by_part": Where(result)}
        if replay and K is not None:
            sim_s, err = Simulate(params, result, K)
            row["replay_max_error_rad"] = err
            row["simulation_seconds"] = sim_s[0]
            row["simulation_cpu_seconds"] = sim_s[1]
        rows[f"{tol:g}"] = row
    return rows


def Measure(tolerances=TOLERANCES, repeat=1, simulate=True, uniform=None, hp=False,
            hp_replay=False) -> dict:
    """Run the benchmark; returns its record."""
    params = ThreeLinkArmParams()
    plant = FlexibleArm(params)
    context = ThreeLinkStartContext(plant)
    load0 = list(os.getloadavg())
    _, warmup = Inverse(plant, context, 1e-3)  # compiles the model's equations for this plant
    rows = {}
    results = {}
    for tol in tolerances:
        best = None
        for _ in range(repeat):
            result, seconds = Inverse(plant, context, tol)
            if best is None or seconds[1] < best[1][1]:
                best = (result, seconds)
        results[tol] = best[0]
        rows[tol] = Record(*best)
    default = results[min(tolerances)]
    table = default.info["tolerance_table"]
    for row in table:
        if row["tolerance"] in rows:
            rows[row["tolerance"]]["predicted_samples"] = row["samples"]
    rec = {
        "benchmark": "three-link flexible arm, long windows (issue 21)",
        "states": int(plant.num_continuous_states()),
        "zero_dynamics_eigenvalues": [[float(v.real), float(v.imag)] for v in
                                      np.sort_complex(default.zero_dynamics.eigenvalues)],
        "preview_zeros": default.info["preview_zeros"],
        "warmup_seconds": warmup,
        "inverse": {f"{tol:g}": rows[tol] for tol in tolerances},
        "tolerance_table": table,
    }
    counts = [rows[t]["collocation_nodes"] for t in tolerances]
    if len(tolerances) >= 2:
        logs = [math.log(1.0 / t) for t in tolerances]
        rec["samples_fit"] = {
            "exponent_in_log_1_over_tol": float(np.polyfit(np.log(logs), np.log(counts), 1)[0]),
            "exponent_in_1_over_tol": float(np.polyfit(np.log(1.0 / np.array(tolerances)),
                                                       np.log(counts), 1)[0]),
            "window_lengths": [rows[t]["window"][1] - rows[t]["window"][0] for t in tolerances],
        }
    if simulate:
        K = LqrGain(plant, context)
        sim_s, err = Simulate(params, default, K)
        inv = rows[min(tolerances)]
        inv_s, inv_cpu = inv["seconds"], inv["cpu_seconds"]
        rec["simulation"] = {"seconds": sim_s[0], "cpu_seconds": sim_s[1],
                             "integrator": "runge_kutta3", "accuracy": 1e-6,
                             "log_period": 0.01, "span": list(default.window),
                             "feedback": "LQR Q = I, R = 10 I"}
        rec["replay_max_error_rad"] = err
        rec["ratio_inverse_to_simulation"] = inv_s / sim_s[0]
        rec["ratio_inverse_to_simulation_cpu"] = inv_cpu / sim_s[1]
        worst = max(inv_s / sim_s[0], inv_cpu / sim_s[1])
        rec["goals"] = {"ratio_at_most_0_2": worst <= RATIO_GOAL,
                        "replay_within_1e-6_rad": err <= REPLAY_GOAL}
    if hp:
        K = LqrGain(plant, context)
        rec["hp"] = MeasureHP(plant, params, context, tolerances, results, K, hp_replay, repeat)
        if len(tolerances) >= 2:
            rec["hp_fit"] = Fit(tolerances, [rec["hp"][f"{t:g}"]["collocation_nodes"]
                                             for t in tolerances])
            rec["hermite_simpson_fit"] = Fit(tolerances, counts)
        if simulate:
            inv = rec["hp"][f"{min(tolerances):g}"]
            rec["hp_ratio_inverse_to_simulation"] = inv["seconds"] / rec["simulation"]["seconds"]
            rec["hp_ratio_inverse_to_simulation_cpu"] = (inv["cpu_seconds"]
                                                         / rec["simulation"]["cpu_seconds"])
    if uniform is not None:
        result, seconds = Inverse(plant, context, uniform, mesh="uniform", tails="collocated")
        rec["uniform"] = {"tolerance": uniform, **Record(result, seconds)}
    rec.update({"python": platform.python_version(), "machine": platform.machine(),
                "cpus": os.cpu_count(), "load_average_start": load0,
                "load_average_end": list(os.getloadavg())})
    return rec


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tolerances", type=float, nargs="+", default=list(TOLERANCES))
    parser.add_argument("--repeat", type=int, default=1, help="inverses per tolerance (best)")
    parser.add_argument("--no-simulation", action="store_true", help="skip the simulation")
    parser.add_argument("--uniform", type=float, metavar="TOL",
                        help="also the uniform default step with collocated tails at TOL")
    parser.add_argument("--hp", action="store_true",
                        help="also the hp collocation (discretization='hp') at each tolerance")
    parser.add_argument("--hp-replay", action="store_true",
                        help="with --hp: a closed-loop replay of the hp inverse at each tolerance")
    parser.add_argument("--json", metavar="PATH", help="write the record (- for stdout)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    if any(not 0 < t < 1 for t in args.tolerances):
        parser.error("--tolerances must be in (0, 1)")
    rec = Measure(tuple(sorted(args.tolerances, reverse=True)), args.repeat,
                  not args.no_simulation, args.uniform, args.hp, args.hp_replay)
    print(f"three-link arm ({rec['states']} states); preview zeros {rec['preview_zeros']}")
    print(f"{'tol':>8} {'inverse [s]':>11} {'cpu [s]':>8} {'samples':>8} {'nodes':>7} "
          f"{'predicted':>9} "
          f"{'window [s]':>18} {'collocated [s]':>18}")
    for tol, r in rec["inverse"].items():
        w, c = r["window"], r["collocated_window"]
        print(f"{tol:>8} {r['seconds']:>11.2f} {r['cpu_seconds']:>8.2f} {r['samples']:>8} "
              f"{r['collocation_nodes']:>7} "
              f"{r.get('predicted_samples', '-'):>9} {f'[{w[0]:.1f}, {w[1]:.1f}]':>18} "
              f"{f'[{c[0]:.1f}, {c[1]:.1f}]':>18}")
    if "samples_fit" in rec:
        f = rec["samples_fit"]
        print(f"nodes ~ log(1/tol)^{f['exponent_in_log_1_over_tol']:.2f} ~ "
              f"(1/tol)^{f['exponent_in_1_over_tol']:.3f}")
    if "simulation" in rec:
        print(f"closed-loop simulation of the window: {rec['simulation']['seconds']:.1f} s "
              f"(CPU {rec['simulation']['cpu_seconds']:.1f} s); "
              f"replay max tip error {rec['replay_max_error_rad']:.3g} rad")
        print(f"inverse / simulation: {rec['ratio_inverse_to_simulation']:.3f} wall, "
              f"{rec['ratio_inverse_to_simulation_cpu']:.3f} CPU (goal <= {RATIO_GOAL}); "
              f"goals {rec['goals']}")
    if "hp" in rec:
        print("hp collocation (discretization='hp'):")
        print(f"{'tol':>8} {'inverse [s]':>11} {'cpu [s]':>8} {'nodes':>7} {'HS nodes':>8} "
              f"{'samples':>8} {'degrees':>8} {'estimate':>9} {'vs HS':>9} {'replay [rad]':>12}")
        for tol, r in rec["hp"].items():
            hs = rec["inverse"][tol]["collocation_nodes"]
            rep = r.get("replay_max_error_rad")
            degrees = f"{r['degrees'][0]}-{r['degrees'][1]}"
            print(f"{tol:>8} {r['seconds']:>11.2f} {r['cpu_seconds']:>8.2f} "
                  f"{r['collocation_nodes']:>7} {hs:>8} {r['samples']:>8} "
                  f"{degrees:>8} {r['a_posteriori_estimate']:>9.2e} "
                  f"{r['difference_from_hermite_simpson']:>9.2e} "
                  f"{'-' if rep is None else f'{rep:.2e}':>12}")
        for tol, r in rec["hp"].items():
            hs = rec["inverse"][tol]["nodes_by_part"]
            print(f"  {tol}: nodes pre / move / post: hp {r['nodes_by_part']}, "
                  f"Hermite-Simpson {hs}")
        if "hp_fit" in rec:
            for name in ("hp_fit", "hermite_simpson_fit"):
                f = rec[name]
                print(f"{name}: nodes ~ log(1/tol)^{f['exponent_in_log_1_over_tol']:.2f} ~ "
                      f"(1/tol)^{f['exponent_in_1_over_tol']:.3f}")
        if "hp_ratio_inverse_to_simulation" in rec:
            print(f"hp inverse / simulation: {rec['hp_ratio_inverse_to_simulation']:.3f} wall, "
                  f"{rec['hp_ratio_inverse_to_simulation_cpu']:.3f} CPU")
    if "uniform" in rec:
        u = rec["uniform"]
        print(f"uniform step, collocated tails at {u['tolerance']:g}: {u['seconds']:.1f} s "
              f"(CPU {u['cpu_seconds']:.1f} s), "
              f"{u['samples']} samples")
    print(f"load average {rec['load_average_start']} -> {rec['load_average_end']} "
          f"({rec['cpus']} cpus)")
    if args.json:
        text = json.dumps(rec, indent=2)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
