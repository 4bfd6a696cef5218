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

Systems (written here, as in ``tests/test_nonlinear_inverse.py``): a 2-DOF mass-spring chain with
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
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import ContinuousStateIndex, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Adder, Linearize, MatrixGain, TrajectorySource
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.robots.flexible_joint import ThesisReference
from drake_stableinv.trajectories import Cycloidal

# ------------------------------------------------------------------------------------------
# benchmark systems
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TwoMassParams:
    m1: float = 1.0
    m2: float = 1.0
    k1: float = 2.0
    k12: float = 4.0
    k3: float = 1.0
    b1: float = 0.3
    b2: float = 0.2
    kappa: float = 0.25
    c: float = 2.0


def _TwoMassM(p, q):
    mu = -p.kappa * (q[0] - 2.0 * q[1])
    one = q[0] * 0.0 + 1.0
    return np.array([[p.m1 * one, mu], [mu, p.m2 * one]])


def _TwoMassC(p, q, v):
    mud = -p.kappa * (v[0] - 2.0 * v[1])
    d = q[0] - q[1]
    s = p.k12 * d + p.k3 * d * d * d
    return np.array([mud * v[1] + p.kappa * v[0] * v[1] + p.k1 * q[0] + s + p.b1 * v[0],
                     mud * v[0] - 2.0 * p.kappa * v[0] * v[1] - s + p.b2 * v[1]])


def _TwoMassAcc(p, q, v, u):
    M, c = _TwoMassM(p, q), _TwoMassC(p, q, v)
    r1, r2 = u - c[0], -c[1]
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return np.array([(M[1, 1] * r1 - M[0, 1] * r2) / det, (-M[1, 0] * r1 + M[0, 0] * r2) / det])


@TemplateSystem.define("BenchTwoMass_")
def BenchTwoMass_(T):
    class Impl(LeafSystem_[T]):
        def _construct(self, params=TwoMassParams(), converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p = params
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort("y", 1, self._Y, {self.all_state_ticket()})

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, converter=converter)

        def num_positions(self):
            return 2

        def MassMatrix(self, q):
            return _TwoMassM(self._p, q)

        def BiasTerm(self, q, v):
            return _TwoMassC(self._p, q, v)

        def InputMatrix(self):
            return np.array([[1.0], [0.0]])

        def OutputMatrix(self):
            return np.array([[1.0, -self._p.c]])

        def MassMatrixBatch(self, q):
            return _TwoMassM(self._p, q)

        def BiasTermBatch(self, q, v):
            return _TwoMassC(self._p, q, v)

        def CalcTimeDerivativesBatch(self, x, u):
            return np.concatenate([x[2:], _TwoMassAcc(self._p, x[:2], x[2:], u[0])])

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            a = _TwoMassAcc(self._p, x[:2], x[2:], self.get_input_port(0).Eval(context)[0])
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

        def _Y(self, context, out):
            x = context.get_continuous_state_vector().CopyToVector()
            out.SetAtIndex(0, x[0] - self._p.c * x[1])

    return Impl


@dataclass(frozen=True)
class CartPoleParams:
    mc: float = 1.0
    mp: float = 0.5
    l: float = 0.5
    L: float = 0.25
    g: float = 9.81
    bc: float = 0.1


def _CartPoleAcc(p, q, v, u):
    s, c = np.sin(q[1]), np.cos(q[1])
    M11, M12, M22 = p.mc + p.mp, p.mp * p.l * c, p.mp * p.l * p.l
    r1 = u + p.mp * p.l * v[1] * v[1] * s - p.bc * v[0]
    r2 = p.mp * p.g * p.l * s
    det = M11 * M22 - M12 * M12
    return np.array([(M22 * r1 - M12 * r2) / det, (-M12 * r1 + M11 * r2) / det])


@TemplateSystem.define("BenchCartPole_")
def BenchCartPole_(T):
    class Impl(LeafSystem_[T]):
        def _construct(self, params=CartPoleParams(), hooks=True, converter=None):  # noqa: B008
            LeafSystem_[T].__init__(self, converter)
            self._p, self._hooks = params, hooks
            self.DeclareContinuousState(2, 2, 0)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
            self.DeclareVectorOutputPort("y", 1, self._Y, {self.all_state_ticket()})
            if hooks:
                self.CalcTimeDerivativesBatch = self._Batch

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._p, other._hooks, converter=converter)

        def _Batch(self, x, u):
            return np.concatenate([x[2:], _CartPoleAcc(self._p, x[:2], x[2:], u[0])])

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            a = _CartPoleAcc(self._p, x[:2], x[2:], self.get_input_port(0).Eval(context)[0])
            derivatives.get_mutable_vector().SetFromVector(np.array([x[2], x[3], a[0], a[1]]))

        def _Y(self, context, out):
            x = context.get_continuous_state_vector().CopyToVector()
            out.SetAtIndex(0, x[0] + self._p.L * x[1])

    return Impl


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
        ("two-mass", lambda: BenchTwoMass_[None](), Cycloidal(0.0, 2.0, [0.0], [1.0]),
         ["auto", "sweep", "min_energy"], {}),
        ("cart-pole", lambda: BenchCartPole_[None](CartPoleParams(), True),
         Cycloidal(0.0, 1.5, [0.0], [1.0]), ["auto", "min_energy"], {}),
        ("cart-pole/autodiff", lambda: BenchCartPole_[None](CartPoleParams(), False),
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

        def inverse(method, h, plant=plant, ref=ref, ctx=ctx, options=options):
            return dsi.ComputeStableInverse(plant, ref, context=ctx, method=method, time_step=h,
                                            **options)

        w0 = time.perf_counter()
        base = inverse("auto", None)  # the default step; includes one-time set-up (compiling)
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
