"""The MultibodyPlant cart-pole of the benchmarks (issue 17): Drake's shipped SDF, its equations of
motion in closed form for CasADi, and its LQR loop (tracking and stabilized replay).

The system is the one of the README's "Your own system" and of ``benchmarks/bench_multibody.py``:
``package://drake/examples/multibody/cart_pole/cart_pole.sdf`` loaded into a continuous
``MultibodyPlant`` (``time_step = 0``), wrapped by
:func:`drake_stableinv.multibody.MakeMultibodyInversionDiagram` with the output ``y`` = the cart
position (joint ``CartSlider``, [m]), at rest with the pole upright (``PolePin`` = pi); the
reference is the cycloidal move of the cart by 0.5 m on [0, 2] s.  Its zero dynamics (the pole
with the cart held on its path) are those of an inverted pendulum: hyperbolic, the output
non-minimum-phase.

CasADi cannot evaluate a ``MultibodyPlant``; :func:`CasadiCartPole` writes the planar cart-pole's
Lagrange equations in CasADi ``SX`` with every parameter read from the plant
(:func:`CartPoleParams.FromPlant`: the masses, the pole's center of mass relative to the pin, its
rotational inertia about the pin axis, the joint axes and damping, gravity and the actuation
matrix), so that a changed model file changes the model.  With ``q = (x, theta)``, the pole's
center of mass at ``p(theta) = (k x + p_x(theta), p_z(theta))`` relative to the pin's rest
position (``k = +-1`` the slider's axis along world x, ``s = +-1`` the pin's axis along world y,
``r = (r_x, r_z)`` the center of mass in the pin's frame, ``p_x = cos(s theta) r_x + sin(s theta)
r_z``, ``p_z = -sin(s theta) r_x + cos(s theta) r_z``, ``L^2 = r_x^2 + r_z^2``):

    (m_c + m_p) xdd + m_p k s p_z thdd - m_p k p_x thd^2 = B_x u - d_x xd
    m_p k s p_z xdd + (m_p L^2 + I) thdd                = B_th u + m_p g s p_x - d_th thd

Checked against the plant's own ``EvalTimeDerivatives`` at random states and inputs
(:func:`benchmarks.casadi_collocation.CheckDynamics`, ``tests/test_benchmarks_cart_pole.py``).

The upright cart-pole is open-loop unstable (the linearization's pole at +4.65 /s): over the
10.3 s window an open-loop replay amplifies any input or initial-state error by about
``e^(4.65 * 10.3) ~ 6e20``, so it measures nothing.  Its inputs are replayed with the LQR
:func:`LqrGain` around the solution's own ``x_d(t)`` (:func:`AddLqrLoop`): exact ``(u_d, x_d)``
are reproduced exactly whatever the gain, and the replay error measures how far a solution's
input and state are from a trajectory of the plant.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    Linearize,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    TrajectorySource,
)

from drake_stableinv.multibody import MakeMultibodyInversionDiagram, MultibodyStartContext

__all__ = ["CART_POLE_URL", "LoadCartPole", "MakeCartPole", "CartPoleParams", "CasadiCartPole",
           "LqrGain", "AddLqrLoop", "LqrTrackingDiagram"]

CART_POLE_URL = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
#: Weights of the LQR of the tracking loop and of the stabilized replay (as
#: ``tests/inversion/multibody_systems.LqrReplay``).
LQR_Q_WEIGHT = 10.0
LQR_R_WEIGHT = 1.0


def LoadCartPole(sdf=None):
    """A continuous, finalized MultibodyPlant of Drake's cart-pole (or of the SDF text ``sdf``)."""
    plant = MultibodyPlant(0.0)
    if sdf is None:
        Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    else:
        Parser(plant).AddModelsFromString(sdf, "sdf")
    plant.Finalize()
    return plant


def MakeCartPole(sdf=None):
    """``(diagram, plant, context)``: the inversion diagram (input ``actuation``, outputs ``y`` =
    the cart position [m] and ``state``) at rest with the pole upright."""
    plant = LoadCartPole(sdf)
    diagram = MakeMultibodyInversionDiagram(plant, ["CartSlider"])
    return diagram, plant, MultibodyStartContext(diagram, plant, {"PolePin": math.pi})


def _Identity(transform, what):
    if not np.allclose(transform.rotation().matrix(), np.eye(3), atol=1e-12):
        raise ValueError(f"{what} is rotated: the closed-form cart-pole needs the shipped model's "
                         "axis-aligned frames")


@dataclass(frozen=True)
class CartPoleParams:
    """The parameters of the planar cart-pole, as read from a MultibodyPlant.

    Attributes
    ----------
    cart_mass, pole_mass : float
        [kg].
    com_x, com_z : float
        The pole's center of mass in the pin joint's child frame at ``theta = 0`` [m].
    pole_inertia : float
        The pole's rotational inertia about its center of mass, about the pin axis [kg m^2].
    slider_sign, pin_sign : float
        ``k``: the slider's axis is ``k`` times world x; ``s``: the pin's axis is ``s`` times
        world y.
    slider_damping, pin_damping : float
        [N s/m], [N m s/rad].
    gravity : float
        ``g`` of the gravity field ``(0, 0, -g)`` [m/s^2].
    actuation : (2, m) ndarray
        ``B`` of the generalized forces ``B u`` on ``(x, theta)``.
    x_index, theta_index : int
        The coordinates' positions in ``q`` (and in ``v``).
    """

    cart_mass: float
    pole_mass: float
    com_x: float
    com_z: float
    pole_inertia: float
    slider_sign: float
    pin_sign: float
    slider_damping: float
    pin_damping: float
    gravity: float
    actuation: np.ndarray
    x_index: int
    theta_index: int

    @classmethod
    def FromPlant(cls, plant, slider="CartSlider", pin="PolePin"):
        """Read the parameters from ``plant`` (a finalized MultibodyPlant of the cart-pole).

        Raises
        ------
        ValueError
            The plant is not a planar cart-pole: other joints, rotated frames, axes not along
            world x / y, gravity not along -z.
        """
        if plant.num_positions() != 2 or plant.num_velocities() != 2:
            raise ValueError(f"a cart-pole has 2 positions, this plant {plant.num_positions()}")
        js, jp = plant.GetJointByName(slider), plant.GetJointByName(pin)
        if not isinstance(js, PrismaticJoint) or not isinstance(jp, RevoluteJoint):
            raise ValueError(f"{slider!r} must be prismatic and {pin!r} revolute")
        if js.frame_on_parent().body().index() != plant.world_body().index():
            raise ValueError(f"{slider!r} must connect the cart to the world")
        cart = js.frame_on_child().body()
        if jp.frame_on_parent().body().index() != cart.index():
            raise ValueError(f"{pin!r} must connect the pole to the cart")
        pole = jp.frame_on_child().body()
        for frame, what in ((js.frame_on_parent(), f"{slider!r}'s parent frame"),
                            (js.frame_on_child(), f"{slider!r}'s child frame"),
                            (jp.frame_on_parent(), f"{pin!r}'s parent frame"),
                            (jp.frame_on_child(), f"{pin!r}'s child frame")):
            _Identity(frame.GetFixedPoseInBodyFrame(), what)
        ax = np.asarray(js.translation_axis(), dtype=float)
        ay = np.asarray(jp.revolute_axis(), dtype=float)
        if not (np.allclose(ax[1:], 0.0) and abs(abs(ax[0]) - 1.0) < 1e-12):
            raise ValueError(f"{slider!r}'s axis must be world x, got {ax}")
        if not (np.allclose(ay[[0, 2]], 0.0) and abs(abs(ay[1]) - 1.0) < 1e-12):
            raise ValueError(f"{pin!r}'s axis must be world y, got {ay}")
        gvec = np.asarray(plant.gravity_field().gravity_vector(), dtype=float)
        if not np.allclose(gvec[:2], 0.0):
            raise ValueError(f"gravity must be along -z, got {gvec}")
        spatial = pole.default_spatial_inertia()  # about the pole's origin, in its frame
        p_BoBcm = np.asarray(spatial.get_com(), dtype=float)
        X_BM = jp.frame_on_child().GetFixedPoseInBodyFrame()
        r = p_BoBcm - np.asarray(X_BM.translation(), dtype=float)  # in M (its rotation is I)
        if abs(r[1]) > 1e-12:
            raise ValueError(f"the pole's center of mass is off the motion plane by {r[1]} m")
        inertia = spatial.Shift(p_BoBcm).CalcRotationalInertia().CopyToFullMatrix3()
        B = np.asarray(plant.MakeActuationMatrix(), dtype=float)
        ix, ith = js.velocity_start(), jp.velocity_start()
        if js.position_start() != ix or jp.position_start() != ith:
            raise ValueError("positions and velocities of the joints are ordered differently")
        return cls(cart_mass=float(cart.default_mass()), pole_mass=float(pole.default_mass()),
                   com_x=float(r[0]), com_z=float(r[2]), pole_inertia=float(inertia[1, 1]),
                   slider_sign=float(np.sign(ax[0])), pin_sign=float(np.sign(ay[1])),
                   slider_damping=float(js.default_damping_vector()[0]),
                   pin_damping=float(jp.default_damping_vector()[0]), gravity=float(-gvec[2]),
                   actuation=B[[ix, ith], :], x_index=int(ix), theta_index=int(ith))


def CasadiCartPole(params: CartPoleParams):
    """CasADi ``Function`` ``f(x, u) -> xdot`` of the cart-pole (state ``[q, v]`` in the plant's
    order), and ``(n_q, m)``: the closed form of the module docstring, in SX.

    Returns
    -------
    (casadi.Function, int, int)
    """
    import casadi as ca

    p = params
    m = p.actuation.shape[1]
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", m)
    ix, ith = p.x_index, p.theta_index
    th, xd, thd = x[ith], x[2 + ix], x[2 + ith]
    k, s, mp = p.slider_sign, p.pin_sign, p.pole_mass
    c, sn = ca.cos(s * th), ca.sin(s * th)
    px = c * p.com_x + sn * p.com_z
    pz = -sn * p.com_x + c * p.com_z
    m11 = p.cart_mass + mp
    m12 = mp * k * s * pz
    m22 = mp * (p.com_x**2 + p.com_z**2) + p.pole_inertia
    Bu = ca.mtimes(ca.DM(p.actuation), u)
    r1 = Bu[0] - p.slider_damping * xd + mp * k * px * thd**2
    r2 = Bu[1] + mp * p.gravity * s * px - p.pin_damping * thd
    det = m11 * m22 - m12 * m12
    xdd = (m22 * r1 - m12 * r2) / det
    thdd = (m11 * r2 - m12 * r1) / det
    acc = [None, None]
    acc[ix], acc[ith] = xdd, thdd
    xdot = ca.vertcat(x[2], x[3], acc[0], acc[1])
    return ca.Function("cart_pole", [x, u], [xdot]), 2, m


def LqrGain(diagram, context):
    """``K`` ``(m, n)``: the LQR (``Q = 10 I``, ``R = I``) of Drake's linearization of ``diagram``
    (input ``actuation``, output ``state``) at ``context`` (the upright rest)."""
    lin = Linearize(diagram, context, input_port_index=diagram.GetInputPort("actuation").get_index(),
                    output_port_index=diagram.GetOutputPort("state").get_index())
    n, m = lin.B().shape
    K, _ = LinearQuadraticRegulator(lin.A(), lin.B(), LQR_Q_WEIGHT * np.eye(n),
                                    LQR_R_WEIGHT * np.eye(m))
    return K


def AddLqrLoop(builder, plant, K, u_traj, x_traj):
    """Close ``u = u_d(t) - K (x - x_d(t))`` around ``plant`` (a system of :func:`MakeCartPole`
    already in ``builder``): trajectory sources of ``u_traj`` ``(m,)`` and ``x_traj`` ``(n,)``,
    the gain, the sum into ``plant``'s ``actuation``."""
    n = K.shape[1]
    m = K.shape[0]
    ud = builder.AddSystem(TrajectorySource(u_traj))
    xd = builder.AddSystem(TrajectorySource(x_traj))
    mux = builder.AddSystem(Multiplexer([n, n]))
    fb = builder.AddSystem(MatrixGain(np.hstack([K, -K])))  # K x_d - K x
    add = builder.AddSystem(Adder(2, m))
    builder.Connect(xd.get_output_port(), mux.get_input_port(0))
    builder.Connect(plant.GetOutputPort("state"), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(), fb.get_input_port())
    builder.Connect(fb.get_output_port(), add.get_input_port(0))
    builder.Connect(ud.get_output_port(), add.get_input_port(1))
    builder.Connect(add.get_output_port(), plant.GetInputPort("actuation"))


def LqrTrackingDiagram(solution, K, sdf=None):
    """The tracking loop ``u = u_d - K (x - x_d)`` (:func:`AddLqrLoop`) of a fresh cart-pole around
    ``solution.u_d``, ``solution.x_d``, and its loggers ``{"y": ...}`` (1 ms).

    Returns
    -------
    (Diagram, dict)
    """
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", MakeCartPole(sdf)[0])
    AddLqrLoop(b, plant, K, solution.u_d, solution.x_d)
    loggers = {"y": LogVectorOutput(plant.GetOutputPort("y"), b, 1e-3)}
    return b.Build(), loggers
