"""Ch. 7: checks of a nonlinear inverse outside its chart, and tracking on the free-floating plant.

The inverse, computed in the tip coordinates ``s = [y, q]`` of :class:`~drake_stableinv.robots.
space_robot.TipCoordinatePlant`, is replayed at its nodes through the zero-momentum model and the
full 18-state plant (:func:`VerifyInverse`) and open loop through :class:`~drake_stableinv.robots.
space_robot.ZeroMomentumPlant` (:func:`ReplayOpenLoop`); the full plant is simulated from rest
under the joint PD law (6.69) / (7.69) ``u = u_d - K_p (theta - theta_d) - K_d (thetadot -
thetadot_d)`` around it (:func:`SimulateTracking`), and the spacecraft's planned pose is the
zero-momentum integral along the inverse (:func:`PlannedSpacecraftMotion`).
"""

import time as _time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.robots.space_robot import (
    ForwardDynamics,
    FullStateFromReduced,
    InertialTerms,
    InverseKinematics,
    Momentum,
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    SpacecraftRates,
    SpaceRobotPlant,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
    ZeroMomentumPlant,
)


def PlannedSpacecraftMotion(robot, times, r, rdot, pose0=(0.0, 0.0, 0.0)):
    """Spacecraft pose ``(x0, y0, theta0)`` (3, N) along ``(r, rdot)`` at zero momentum (the
    integral of ``vdot = J_v(r) rdot``, trapezoid rule on ``times``) from ``pose0``."""
    times = np.asarray(times, dtype=float)
    thd = SpacecraftRates(robot, np.zeros(times.size), r, rdot)[2]
    theta0 = pose0[2] + np.concatenate([[0.0], np.cumsum(0.5 * (thd[1:] + thd[:-1]) * np.diff(times))])
    v = SpacecraftRates(robot, theta0, r, rdot)
    out = np.zeros((3, times.size))
    out[2] = theta0
    for k in range(2):
        out[k] = pose0[k] + np.concatenate([[0.0], np.cumsum(0.5 * (v[k, 1:] + v[k, :-1])
                                                             * np.diff(times))])
    return out


def VerifyInverse(robot, result, reference, max_samples: int = 300) -> dict:
    """Residuals of the inverse at its nodes (breaks of ``reference`` excluded): the zero-momentum
    model, the full plant at zero momentum (spacecraft on its planned path), its momentum rate and
    the output; the accelerations relative to ``max |rdd_d|``."""
    times = np.asarray(result.times, dtype=float)
    breaks = np.concatenate([[reference.t0, reference.tf], np.asarray(reference.breaks())])
    keep = np.ones(times.size, bool)
    keep[[0, -1]] = False
    for b in breaks:
        keep &= np.abs(times - b) > 1e-9 * max(1.0, abs(b))
    idx = np.nonzero(keep)[0]
    idx = idx[np.unique(np.linspace(0, idx.size - 1, min(idx.size, max_samples)).astype(int))]
    t = times[idx]
    X = result.x_samples[:, idx]
    U = result.u_samples[:, idx]
    Xd = np.column_stack([result.x_d.EvalDerivative(tk, 1).ravel() for tk in t])
    r, rd = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    J = TipJacobian(robot, r)
    qdd = Xd[8:]
    a = Xd[6:8] - np.einsum("ijK,jK->iK", J[:, 2:], qdd) - TipVelocityProduct(robot, r, rd)
    thdd = np.linalg.solve(np.moveaxis(J[:, :2], -1, 0), a.T[:, :, None])[:, :, 0].T
    rdd = np.vstack([thdd, qdd])
    scale = max(float(np.abs(rdd).max()), 1e-300)
    # the spacecraft on its planned (zero-momentum) path through all nodes of the inverse
    r_all, rd_all = ReducedFromTipCoordinates(robot, result.x_samples[:6], result.x_samples[6:])
    pose = PlannedSpacecraftMotion(robot, times, r_all, rd_all)[:, idx]
    red, full, mom = 0.0, 0.0, 0.0
    for k in range(t.size):
        rdd_red = ReducedForwardDynamics(robot, r[:, k], rd[:, k], U[:, k])
        red = max(red, float(np.abs(rdd_red - rdd[:, k]).max()))
        psi, psid = FullStateFromReduced(robot, r[:, k], rd[:, k], pose[:, k])
        psidd = ForwardDynamics(robot, psi, psid, U[:, k])
        full = max(full, float(np.abs(psidd[3:] - rdd[:, k]).max()))
        M, H = InertialTerms(robot, psi, psid)
        mom = max(mom, float(np.abs(M[:3] @ psidd + H[:3]).max()))
    y_res = float(np.abs(TipPosition(robot, r) - reference.value(t)).max())
    return {"reduced_model_residual": red / scale, "full_plant_residual": full / scale,
            "output_residual_m": y_res, "momentum_rate": mom, "num_samples": int(t.size)}


def ReplayOpenLoop(robot, result, reference, *, num_windows: int = 5,
                   horizon: float = 1.0, accuracy: float = 1e-8) -> dict:
    """Max tip error of ``u_d`` alone driving :class:`ZeroMomentumPlant` from ``(r_d, rdot_d)``
    over ``num_windows`` windows of ``horizon`` s in ``[t0, tf]`` (longer horizons are not
    meaningful: the zero dynamics is unstable)."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ZeroMomentumPlant(robot))
    src = builder.AddNamedSystem("u_d", TrajectorySource(result.u_d))
    builder.Connect(src.get_output_port(), plant.GetInputPort("u"))
    log = LogVectorOutput(plant.GetOutputPort("y"), builder, 0.01)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    starts = np.linspace(reference.t0, reference.tf - horizon, num_windows)
    worst = 0.0
    for t_s in starts:
        x = result.x_d.value(t_s).ravel()
        r, rd = ReducedFromTipCoordinates(robot, x[:6], x[6:])
        ctx.SetTime(float(t_s))
        pctx.SetContinuousState(np.concatenate([r, rd]))
        log.FindMutableLog(ctx).Clear()
        sim.Initialize()
        sim.AdvanceTo(float(t_s + horizon))
        data = log.FindLog(ctx)
        worst = max(worst, float(np.abs(data.data() - reference.value(data.sample_times())).max()))
    return {"max_error_m": worst, "horizon_s": float(horizon),
            "starts": [float(t) for t in starts]}


def MakeJointPdDiagram(plant, u_d, joint_d, gains, log_period: float = 0.01):
    """``(diagram, loggers y, x, u)``: ``u = u_d + K (z_d - z)``, ``z = [theta, thetadot]`` from
    the plant's state (``u_d`` None: PD alone)."""
    K = gains.Matrix()
    S = np.zeros((4, 18))
    S[0, 3] = S[1, 4] = S[2, 12] = S[3, 13] = 1.0
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    zd = builder.AddNamedSystem("joint_d", TrajectorySource(joint_d))
    gd = builder.AddNamedSystem("K_zd", MatrixGain(K))
    gx = builder.AddNamedSystem("K_z", MatrixGain(-K @ S))
    add = builder.AddNamedSystem("feedback", Adder(3 if u_d is not None else 2, 2))
    builder.Connect(zd.get_output_port(), gd.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), gx.get_input_port())
    builder.Connect(gd.get_output_port(), add.get_input_port(0))
    builder.Connect(gx.get_output_port(), add.get_input_port(1))
    if u_d is not None:
        src = builder.AddNamedSystem("u_d", TrajectorySource(u_d))
        builder.Connect(src.get_output_port(), add.get_input_port(2))
    builder.Connect(add.get_output_port(), plant.GetInputPort("u"))
    loggers = {
        "y": LogVectorOutput(plant.GetOutputPort("y"), builder, log_period),
        "x": LogVectorOutput(plant.GetOutputPort("state"), builder, log_period),
        "u": LogVectorOutput(add.get_output_port(), builder, log_period),
    }
    diagram = builder.Build()
    return diagram, loggers


# Drake's RK3 error control.  1e-5 gives the same tip errors as 1e-7 to 3 digits, 6 times faster.
TRACKING_ACCURACY = 1e-5


def SimulateTracking(robot, u_d, joint_d, gains, *, start_time: float, end_time: float, theta_start,
                     accuracy: float = TRACKING_ACCURACY, log_period: float = 0.01):
    """``(times, y, x, u, runtime_s)`` of the full plant from rest (spacecraft at pose 0,
    undeformed arm at ``theta_start``) under the joint PD law."""
    # Not simulation.SimulateDiagram: the runs start at the inverse's t_a < 0, where it samples the
    # loggers itself, stopping the integrator at every sample; the report's tracking values are
    # those of this run (Drake's loggers, which record from t = 0 on).
    diagram, loggers = MakeJointPdDiagram(SpaceRobotPlant(robot), u_d, joint_d, gains, log_period)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    ctx.SetTime(start_time)
    x0 = np.zeros(18)
    x0[3:5] = theta_start
    diagram.GetSubsystemByName("plant").GetMyMutableContextFromRoot(ctx).SetContinuousState(x0)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    sim.Initialize()
    t = _time.perf_counter()
    sim.AdvanceTo(end_time)
    runtime = _time.perf_counter() - t
    logs = {k: v.FindLog(ctx) for k, v in loggers.items()}
    return (logs["y"].sample_times(), logs["y"].data(), logs["x"].data(), logs["u"].data(),
            runtime)


def RigidJointTrajectory(robot, reference, t_a, t_b, n=4001):
    """``[theta; thetadot]`` of the rigid inverse kinematics of ``reference`` (the baseline's)."""
    times = np.linspace(t_a, t_b, n)
    y = reference.value(times)
    th = InverseKinematics(robot, y, np.zeros((4, n)))
    thd = np.gradient(th, times, axis=1)
    thdd = np.gradient(thd, times, axis=1)
    return PiecewisePolynomial.CubicHermite(times, np.vstack([th, thd]), np.vstack([thd, thdd]))


def MomentumDrift(robot, x):
    """Max over the logged samples of the change of ``(P_x, P_y, L)`` [kg m/s, kg m^2/s]."""
    h0 = Momentum(robot, x[:9, 0], x[9:, 0])
    return max(float(np.abs(Momentum(robot, x[:9, k], x[9:, k]) - h0).max())
               for k in range(0, x.shape[1], max(1, x.shape[1] // 2000)))
