"""Ch. 7: the panels of the figures (Figures 7.2-7.5 analogs) on given matplotlib axes."""

import numpy as np

from drake_stableinv.robots.space_robot import ArmPolylines, InverseKinematics, SpacecraftOutline


def DrawPlannedMotion(ax, robot, ref):
    """Fig. 7.2: the rigid arm along the planned tip path, positions 1-5."""
    import matplotlib  # not at import time: the command line loads this module

    T = ref.tf - ref.t0
    colors = matplotlib.colormaps["viridis"]
    for k, tau in enumerate(np.linspace(0.0, 1.0, 5)):
        y = ref.value(ref.t0 + tau * T)
        th = InverseKinematics(robot, y, np.zeros(4))
        psi = np.concatenate([[0.0, 0.0, 0.0], th, np.zeros(4)])
        for link in ArmPolylines(robot, psi):
            ax.plot(link[:, 0], link[:, 1], "-", color=colors(k / 4), lw=2)
        ax.annotate(str(k + 1), ArmPolylines(robot, psi)[1][-1])
    box = SpacecraftOutline(robot, np.zeros(9))
    ax.plot(box[:, 0], box[:, 1], "k-")
    ax.set_aspect("equal")
    ax.set_title("Fig. 7.2: planned motion, positions 1-5\n(rigid arm, spacecraft fixed)", fontsize=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def DrawPlannedTip(ax, ref):
    """Fig. 7.3: the planned tip trajectory (7.35)."""
    T = ref.tf - ref.t0
    t = np.linspace(ref.t0 - 2, ref.tf + 2, 800)
    yv = ref.value(t)
    ax.plot(t, yv[0], label="y1 (planned)")
    ax.plot(t, yv[1], label="y2 (planned)")
    ax.set_title(f"Fig. 7.3: planned tip trajectory (7.35), tf - t0 = {T:.3f} s", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip position y (body frame) [m]")
    ax.legend()


def DrawFeedforward(ax, exp):
    """Fig. 7.4: ``u_d`` of the nonlinear inverse and of the planning's linear inverse."""
    ref = exp.plan.reference
    T = ref.tf - ref.t0
    if exp.inverse is not None:
        tt = np.linspace(*exp.inverse.window, 2000)
        ud = np.column_stack([exp.inverse.u_d.value(x).ravel() for x in tt])
        ax.plot(tt, ud[0], label="u_d,1 (nonlinear)")
        ax.plot(tt, ud[1], label="u_d,2 (nonlinear)")
    t = ref.t0 + np.linspace(exp.model.pre_offsets.min(), T + exp.model.post_offsets.max(), 1500)
    S = exp.model.Signals(t - exp.problem.t0, T)
    lin = np.einsum("iKk,k->iK", S, exp.plan.p.reshape(-1))
    ax.plot(t, lin[0], "--", label="u_d,1 (linear, planning)")
    ax.plot(t, lin[1], "--", label="u_d,2 (linear, planning)")
    which = "planned" if getattr(exp, "exact_plan", None) is None else "linear-model plan's"
    ax.set_title("Fig. 7.4: u_d; nonlinear (exact model) of the inverted move,\n"
                 f"linear (planning model) of the {which} {T:.3f} s move", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("joint torque u_d [N m]")
    ax.legend(fontsize=8)


def DrawTracking(ax, exp):
    """Fig. 7.5: ``y_d`` and the simulated tip, with feedforward + PD and with PD alone."""
    if exp.sim is not None:
        ts = exp.sim["times"]
        ax.plot(ts, exp.inverse_reference.value(ts)[0], "k-", label="y_d1")
        ax.plot(ts, exp.inverse_reference.value(ts)[1], "k-", label="y_d2")
        ax.plot(ts, exp.sim["y"][0], "--", label="y1 (inverse + PD)")
        ax.plot(ts, exp.sim["y"][1], "--", label="y2 (inverse + PD)")
        ax.plot(ts, exp.sim["baseline_y"][0], ":", label="y1 (PD alone)")
        ax.plot(ts, exp.sim["baseline_y"][1], ":", label="y2 (PD alone)")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no inverse / simulation", ha="center", transform=ax.transAxes)
    if exp.inverse_reference is not None:
        Ti = exp.inverse_reference.tf - exp.inverse_reference.t0
        label = "planned move" if exp.inverse_error is None else "shortest feasible move"
        ax.set_title(f"Fig. 7.5: y_d and simulated tip (free-floating plant)\n{label}, "
                     f"tf - t0 = {Ti:.3f} s", fontsize=10)
    else:
        ax.set_title("Fig. 7.5: planned and simulated tip", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip position y (body frame) [m]")
