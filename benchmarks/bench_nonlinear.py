"""Cost of the nonlinear stable inverses ("auto", "sweep", "min_energy") against one closed-loop
Drake simulation of the same window, and its growth with the number of samples.

For every benchmark system the engine's default step ``h`` (of ``method="auto"``) gives ``N``
samples; every method is timed at the steps ``h, h/2, h/4, h/8`` (``N, 2N, 4N, 8N`` samples).  The
table gives the wall time (the minimum of ``--repeat`` calls on the same plant object, so one-time
set-up such as compiling a model's equations is excluded; the first call is reported separately),
the CPU time of the process, the ratio to one closed-loop simulation (plant + LQR state feedback
around ``x_d`` + feedforward ``u_d``, Drake's RK3 at accuracy 1e-6, over the inverse's window;
the minimum of ``--repeat`` runs before and after the inverses, in the same process) and the growth
factor when N doubles.  The summary fits ``time ~ N^p`` by least squares over the four sizes.
The goal (issue 3): ``auto`` at the default step costs no more than one such simulation
(ratio <= 1), and the cost is linear in N (fitted exponent p <= 1.2).

Systems (``tests/systems.py``, shared with the tests): a 2-DOF mass-spring chain with
configuration-dependent inertia (mechanical; both methods apply; batch hooks), a cart-pole with the
output ``x + L theta`` (generic, open-loop unstable; with the ``CalcTimeDerivativesBatch`` hook and,
as ``cart-pole/autodiff``, per-sample AutoDiff: ``fast_path="none"``), and (unless ``--no-robots``)
the Chapter 5 flexible-joint robot and the Chapter 6 two-link flexible arm (no batch hooks: their own
symbolic equations compiled to numpy, the ``"symbolic"`` fast path; ``min_energy`` on its default,
the generic ``"system"`` reference dynamics).

    python benchmarks/bench_nonlinear.py [--json PATH] [--quick] [--no-robots] [--repeat R]
                                         [--skip SYSTEM/METHOD ...]
"""

import argparse
import importlib.metadata
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, Linearize, MatrixGain, TrajectorySource

if __package__ in (None, ""):  # run as a script: the repository root holds tests/ and benchmarks/
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from drake_stableinv.robots.flexible_joint import ThesisReference  # noqa: E402
from drake_stableinv.trajectories import Cycloidal  # noqa: E402
from tests.systems import CartPole, CartPoleParams, TwoMassPlant  # noqa: E402

# ------------------------------------------------------------------------------------------
# measurement
# ------------------------------------------------------------------------------------------


def _Gain(plant, context):
    lin = Linearize(plant, context, input_port_index=plant.get_input_port(0).get_index(),
                    output_port_index=plant.GetOutputPort("y").get_index())
    n = lin.A().shape[0]
    K, _ = LinearQuadraticRegulator(lin.A(), lin.B(), np.eye(n) * 10.0, np.eye(lin.B().shape[1]))
    return K


class ClosedLoop:
    """One closed-loop simulation ``u = u_d + K (x_d - x)`` over the window of ``result``, built
    once (``plant`` is a fresh plant object, owned by the diagram) and timed by :meth:`Simulate`."""

    def __init__(self, plant, result, K):
        b = DiagramBuilder()
        p = b.AddSystem(plant)
        ud = b.AddSystem(TrajectorySource(result.u_d))
        xd = b.AddSystem(TrajectorySource(result.x_d))
        kx = b.AddSystem(MatrixGain(-K))
        kxd = b.AddSystem(MatrixGain(K))
        add = b.AddSystem(Adder(3, K.shape[0]))
        b.Connect(p.GetOutputPort("state"), kx.get_input_port())
        b.Connect(xd.get_output_port(), kxd.get_input_port())
        b.Connect(ud.get_output_port(), add.get_input_port(0))
        b.Connect(kx.get_output_port(), add.get_input_port(1))
        b.Connect(kxd.get_output_port(), add.get_input_port(2))
        b.Connect(add.get_output_port(), p.get_input_port(0))
        self._plant = p
        self._sim = Simulator(b.Build())
        self._window = result.window
        self._x0 = result.x_d.value(result.window[0]).ravel()

    def Simulate(self):
        """Run the simulation from ``x_d(t_a)`` at ``t_a`` to ``t_b``; returns the wall time [s]."""
        sim = self._sim
        ctx = sim.get_mutable_context()
        t_a, t_b = self._window
        ctx.SetTime(t_a)
        self._plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(self._x0)
        ResetIntegratorFromFlags(sim, "runge_kutta3", 0.1)
        sim.get_mutable_integrator().set_target_accuracy(1e-6)
        sim.Initialize()
        start = time.perf_counter()
        sim.AdvanceTo(t_b)
        return time.perf_counter() - start


def Cases(robots):
    """``(name, make_plant, reference, methods, options)`` of the benchmark systems."""
    cases = [
        ("two-mass", lambda: TwoMassPlant(), Cycloidal(0.0, 2.0, [0.0], [1.0]),
         ["auto", "sweep", "min_energy"], {}),
        ("cart-pole", lambda: CartPole(CartPoleParams(), True),
         Cycloidal(0.0, 1.5, [0.0], [1.0]), ["auto", "min_energy"], {}),
        ("cart-pole/autodiff", lambda: CartPole(CartPoleParams(), False),
         Cycloidal(0.0, 1.5, [0.0], [1.0]), ["auto"], {"fast_path": "none"}),
    ]
    if robots:
        from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
        from drake_stableinv.robots.flexible_joint import FlexibleJointPlant

        cases.append(("flexible-joint", FlexibleJointPlant, ThesisReference(),
                      ["auto", "sweep", "min_energy"], {}))
        cases.append(("two-link-arm", lambda: FlexibleArm(TwoLinkParams().ToArmParams()),
                      Cycloidal(0.0, 1.0, [0.0, 0.0], [0.5, 0.5]), ["auto", "sweep", "min_energy"],
                      {}))
    return cases


def _Timed(fn, repeat):
    """``(min wall [s], min CPU [s], last value)`` of ``repeat`` calls of ``fn``."""
    wall, cpu, value = [], [], None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        value = fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu), value


def FitExponent(samples, times):
    """Least-squares slope ``p`` of ``log(time)`` against ``log(N)``."""
    x, y = np.log(np.asarray(samples, float)), np.log(np.asarray(times, float))
    return float(np.polyfit(x, y, 1)[0])


def Run(quick=False, robots=True, repeat=3, factors=(1, 2, 4, 8), skip=()):
    """Measure every case (but the ``"system/method"`` names in ``skip``); returns ``(rows,
    summary)`` (lists of dicts)."""
    rows, summary = [], []
    if quick:
        factors, repeat = factors[:2], 1
    for name, make_plant, ref, methods, options in Cases(robots):
        methods = [m for m in methods if f"{name}/{m}" not in skip]
        plant = make_plant()
        ctx = plant.CreateDefaultContext()
        plant.get_input_port(0).FixValue(ctx, np.zeros(plant.get_input_port(0).size()))
        K = _Gain(plant, ctx)

        def inverse(method, h, plant=plant, ref=ref, ctx=ctx, options=options, **extra):
            return dsi.ComputeStableInverse(plant, ref, context=ctx, method=method, time_step=h,
                                            **options, **extra)

        w0 = time.perf_counter()
        # the uniform grid's default step (the error-controlled grid's info["time_step"] is its
        # largest step, too coarse as a uniform one); includes one-time set-up (compiling)
        base = inverse("auto", None, mesh="uniform")
        first_s = time.perf_counter() - w0
        h = base.info["time_step"]
        loop = ClosedLoop(make_plant(), base, K)
        sim = [_Timed(loop.Simulate, repeat)]
        measured = []
        for method in methods:
            for f in factors:
                wall, cpu, r = _Timed(lambda method=method, f=f, h=h: inverse(method, h / f),
                                       repeat)
                measured.append((method, f, wall, cpu, r))
        sim.append(_Timed(loop.Simulate, repeat))
        sim_wall = min(s[0] for s in sim)
        sim_cpu = min(s[1] for s in sim)
        for method in methods:
            mine = [m for m in measured if m[0] == method]
            prev = None
            for _, f, wall, cpu, r in mine:
                rows.append({
                    "system": name, "method": method, "used": r.method,
                    "fast_path": r.info["fast_path"], "samples": int(r.times.size),
                    "time_step": h / f, "time_s": wall, "cpu_s": cpu,
                    "us_per_sample": 1e6 * wall / r.times.size, "iterations": int(r.iterations),
                    "simulation_s": sim_wall, "simulation_cpu_s": sim_cpu,
                    "ratio_to_simulation": wall / sim_wall, "cpu_ratio": cpu / sim_cpu,
                    "growth": None if prev is None else wall / prev,
                    "window": list(r.window), "u_d_peak": r.Metrics().u_d_peak,
                })
                prev = wall
            n = [int(m[4].times.size) for m in mine]
            summary.append({
                "system": name, "method": method, "samples_N": n[0],
                "default_time_step": h, "first_call_s": first_s if method == "auto" else None,
                "ratio_at_N": mine[0][2] / sim_wall, "cpu_ratio_at_N": mine[0][3] / sim_cpu,
                "exponent": FitExponent(n, [m[2] for m in mine]) if len(n) > 1 else None,
                "cpu_exponent": FitExponent(n, [m[3] for m in mine]) if len(n) > 1 else None,
            })
    return rows, summary


def PrintTable(rows, summary, out=sys.stdout):
    """Print the measurements and the summary."""
    head = (f"{'system':19s} {'method':10s} {'used':10s} {'fast path':9s} {'N':>7s} "
            f"{'h [ms]':>7s} {'time [s]':>8s} {'cpu [s]':>7s} {'us/N':>6s} {'it':>2s} "
            f"{'sim [s]':>7s} {'ratio':>6s} {'x2':>5s}")
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in rows:
        g = "" if r["growth"] is None else f"{r['growth']:.2f}"
        print(f"{r['system']:19s} {r['method']:10s} {r['used']:10s} {r['fast_path']:9s} "
              f"{r['samples']:7d} {1e3 * r['time_step']:7.3f} {r['time_s']:8.3f} "
              f"{r['cpu_s']:7.3f} {r['us_per_sample']:6.1f} {r['iterations']:2d} "
              f"{r['simulation_s']:7.3f} {r['ratio_to_simulation']:6.2f} {g:>5s}", file=out)
    print(file=out)
    head = (f"{'system':19s} {'method':10s} {'N':>7s} {'ratio at N':>10s} {'cpu ratio':>9s} "
            f"{'exponent':>8s} {'cpu exp.':>8s}  goal (ratio <= 1, exponent <= 1.2)")
    print(head, file=out)
    print("-" * len(head), file=out)
    for s in summary:
        p = "" if s["exponent"] is None else f"{s['exponent']:.2f}"
        pc = "" if s["cpu_exponent"] is None else f"{s['cpu_exponent']:.2f}"
        ok = s["ratio_at_N"] <= 1.0 and (s["exponent"] is None or s["exponent"] <= 1.2)
        print(f"{s['system']:19s} {s['method']:10s} {s['samples_N']:7d} {s['ratio_at_N']:10.2f} "
              f"{s['cpu_ratio_at_N']:9.2f} {p:>8s} {pc:>8s}  {'met' if ok else 'NOT met'}",
              file=out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the measurements to this JSON file")
    parser.add_argument("--quick", action="store_true", help="N and 2N only, one repeat")
    parser.add_argument("--no-robots", action="store_true",
                        help="skip the flexible-joint robot and the two-link arm")
    parser.add_argument("--robots", action="store_true", help=argparse.SUPPRESS)  # the default
    parser.add_argument("--repeat", type=int, default=3, help="timed calls per point (min)")
    parser.add_argument("--skip", action="append", default=[], metavar="SYSTEM/METHOD",
                        help="leave out one system's method (repeatable), e.g. "
                        "two-link-arm/min_energy")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    rows, summary = Run(quick=args.quick, robots=not args.no_robots, repeat=args.repeat,
                        skip=set(args.skip))
    PrintTable(rows, summary)
    if args.json:
        report = {
            "benchmark": "nonlinear stable inversion vs one closed-loop simulation",
            "command": " ".join(["python", "benchmarks/bench_nonlinear.py", *(argv or sys.argv[1:])]),
            "versions": {"package": dsi.__version__, "drake": importlib.metadata.version("drake"),
                         "python": platform.python_version()},
            "cpus": os.cpu_count(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "rows": rows,
            "summary": summary,
        }
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
