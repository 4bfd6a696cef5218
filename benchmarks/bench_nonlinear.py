"""Cost of the nonlinear stable inverses ("sweep", "min_energy", "auto") against one closed-loop
Drake simulation of the same window.

For every benchmark system and method the inverse is computed on grids of N, 2N and 4N samples
(time steps h, h/2, h/4); the table gives the wall time, the time per sample, the ratio to one
closed-loop simulation (plant + LQR state feedback around ``x_d`` + feedforward ``u_d``, Drake's
RK3 at accuracy 1e-6, over the inverse's window) and the growth factor of the time when N doubles
(linear cost: ~2).  The goal: ``auto`` costs no more than one such simulation, and linear growth.

Systems (written here, as in ``tests/test_nonlinear_inverse.py``): a 2-DOF mass-spring chain with
configuration-dependent inertia (mechanical; both methods apply; batch hooks), a cart-pole with the
output ``x + L theta`` (generic, open-loop unstable; with the ``CalcTimeDerivativesBatch`` hook and,
as ``cart-pole/autodiff``, per-sample AutoDiff: ``fast_path="none"``), and with ``--robots`` the
Chapter 5 flexible-joint robot and the Chapter 6 two-link flexible arm (no batch hooks: their own
symbolic equations compiled to numpy, the ``"symbolic"`` fast path).

    python benchmarks/bench_nonlinear.py [--json PATH] [--quick] [--robots]
"""

import argparse
import importlib.metadata
import json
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
from drake_stableinv.trajectories import Cycloidal, ThesisFlexibleJointReference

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


def SimulateClosedLoop(plant, result, K):
    """Wall time of one closed-loop simulation ``u = u_d + K (x_d - x)`` over the window."""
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
    sim = Simulator(b.Build())
    ctx = sim.get_mutable_context()
    t_a, t_b = result.window
    ctx.SetTime(t_a)
    p.GetMyMutableContextFromRoot(ctx).SetContinuousState(result.x_d.value(t_a).ravel())
    ResetIntegratorFromFlags(sim, "runge_kutta3", 0.1)
    sim.get_mutable_integrator().set_target_accuracy(1e-6)
    start = time.perf_counter()
    sim.AdvanceTo(t_b)
    return time.perf_counter() - start


def Cases(robots):
    two = BenchTwoMass_[None]()
    cart = BenchCartPole_[None](CartPoleParams(), True)
    cart_ad = BenchCartPole_[None](CartPoleParams(), False)
    cases = [
        ("two-mass", two, Cycloidal(0.0, 2.0, [0.0], [1.0]), 8e-3, ["sweep", "min_energy", "auto"]),
        ("cart-pole", cart, Cycloidal(0.0, 1.5, [0.0], [1.0]), 8e-3, ["min_energy", "auto"]),
        ("cart-pole/autodiff", cart_ad, Cycloidal(0.0, 1.5, [0.0], [1.0]), 1.6e-2, ["auto"]),
    ]
    if robots:
        from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams
        from drake_stableinv.robots.flexible_joint import FlexibleJointPlant

        cases.append(("flexible-joint", FlexibleJointPlant(), ThesisFlexibleJointReference(),
                      3.2e-3, ["auto", "min_energy"]))
        cases.append(("two-link-arm", FlexibleArm(TwoLinkParams().ToArmParams()),
                      Cycloidal(0.0, 1.0, [0.0, 0.0], [0.5, 0.5]), 3e-3, ["auto"]))
    return cases


def Run(quick=False, robots=False):
    rows = []
    factors = (1, 2) if quick else (1, 2, 4)
    for name, plant, ref, h0, methods in Cases(robots):
        options = {"fast_path": "none"} if name.endswith("/autodiff") else {}
        ctx = plant.CreateDefaultContext()
        plant.get_input_port(0).FixValue(ctx, np.zeros(plant.get_input_port(0).size()))
        K = _Gain(plant, ctx)
        sim_time = None
        for method in methods:
            prev = None
            for f in factors:
                start = time.perf_counter()
                r = dsi.ComputeStableInverse(plant, ref, context=ctx, method=method,
                                             time_step=h0 / f, **options)
                elapsed = time.perf_counter() - start
                if sim_time is None:
                    sim_time = SimulateClosedLoop(plant, r, K)
                rows.append({
                    "system": name,
                    "method": method,
                    "used": r.method,
                    "samples": int(r.times.size),
                    "time_s": elapsed,
                    "us_per_sample": 1e6 * elapsed / r.times.size,
                    "iterations": int(r.iterations),
                    "simulation_s": sim_time,
                    "ratio_to_simulation": elapsed / sim_time,
                    "growth": None if prev is None else elapsed / prev,
                    "fast_path": r.info["fast_path"],
                    "window": list(r.window),
                    "u_d_peak": r.Metrics().u_d_peak,
                })
                prev = elapsed
    return rows


def PrintTable(rows, out=sys.stdout):
    head = (f"{'system':20s} {'method':11s} {'used':11s} {'fast path':9s} {'N':>7s} "
            f"{'time [s]':>9s} {'us/sample':>9s} {'iter':>4s} {'sim [s]':>8s} {'ratio':>6s} "
            f"{'x2 growth':>9s}")
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in rows:
        g = "" if r["growth"] is None else f"{r['growth']:.2f}"
        print(f"{r['system']:20s} {r['method']:11s} {r['used']:11s} {r['fast_path']:9s} "
              f"{r['samples']:7d} "
              f"{r['time_s']:9.3f} {r['us_per_sample']:9.1f} {r['iterations']:4d} "
              f"{r['simulation_s']:8.3f} {r['ratio_to_simulation']:6.2f} {g:>9s}", file=out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the measurements to this JSON file")
    parser.add_argument("--quick", action="store_true", help="N and 2N only")
    parser.add_argument("--robots", action="store_true",
                        help="also the flexible-joint robot (per-sample evaluation; slow)")
    args = parser.parse_args(argv)
    rows = Run(quick=args.quick, robots=args.robots)
    PrintTable(rows)
    if args.json:
        report = {
            "benchmark": "nonlinear stable inversion vs one closed-loop simulation",
            "versions": {"package": dsi.__version__, "drake": importlib.metadata.version("drake"),
                         "python": platform.python_version()},
            "rows": rows,
        }
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
