"""Drake's shipped models (and a chain built here) as MultibodyPlants for the inversion tests and
the benchmark, and an LQR-stabilized replay of an inverse."""

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain, Multiplexer

from drake_stableinv.multibody import MakeMultibodyInversionDiagram, MultibodyStartContext
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram

CART_POLE_URL = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
ACROBOT_URL = "package://drake/examples/acrobot/Acrobot.urdf"


def LoadPlant(url):
    """A continuous, finalized MultibodyPlant of the model at ``url``."""
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromUrl(url)
    plant.Finalize()
    return plant


def ChainUrdf(num_links=3, actuated=(1, 2), length=0.5, mass=1.0, damping=0.05):
    """A planar chain of ``num_links`` uniform rods (pin joints about y, one passive), as URDF.

    Links ``link{i}`` of ``length`` [m] and ``mass`` [kg] hang along -z at q = 0; joints
    ``joint{i}``, with viscous ``damping`` [N m s/rad]; the joints in ``actuated`` have motors.
    """
    inertia = mass * length**2 / 12.0
    parts = ['<?xml version="1.0"?>', '<robot name="chain">', '<link name="base"/>']
    parent = "base"
    for i in range(num_links):
        z0 = 0.0 if i == 0 else -length
        parts += [
            f'<link name="link{i}"><inertial><origin xyz="0 0 {-length / 2}"/>'
            f'<mass value="{mass}"/><inertia ixx="{inertia}" iyy="{inertia}" izz="1e-4" '
            'ixy="0" ixz="0" iyz="0"/></inertial></link>',
            f'<joint name="joint{i}" type="continuous"><parent link="{parent}"/>'
            f'<child link="link{i}"/><origin xyz="0 0 {z0}"/><axis xyz="0 1 0"/>'
            f'<dynamics damping="{damping}"/></joint>',
        ]
        if i in actuated:
            parts.append(f'<transmission type="SimpleTransmission" name="t{i}">'
                         f'<actuator name="motor{i}"/><joint name="joint{i}"/>'
                         '<mechanicalReduction>1</mechanicalReduction></transmission>')
        parent = f"link{i}"
    parts += [f'<link name="tip"/><joint name="tip_weld" type="fixed"><parent link="{parent}"/>'
              f'<child link="tip"/><origin xyz="0 0 {-length}"/></joint>', "</robot>"]
    return "\n".join(parts)


def LoadChain(**kwargs):
    """A continuous MultibodyPlant of :func:`ChainUrdf` (welded to the world at ``base``)."""
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(ChainUrdf(**kwargs), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    return plant


def Problem(load, outputs, positions):
    """``(diagram, plant, context)``: a fresh inversion diagram at rest at ``positions``."""
    plant = load()
    diagram = MakeMultibodyInversionDiagram(plant, outputs)
    return diagram, plant, MultibodyStartContext(diagram, plant, positions)


def LqrReplay(make, result, *, Q=None, R=None, integrator="runge_kutta3", accuracy=1e-6,
              extra=1.0):
    """Max |y - y_d| of the loop ``u = u_d - K (x - x_d)`` (LQR of the linearization at the start)
    from ``x_d(t_a)`` over the window and ``extra`` seconds after it, and the simulation's wall
    time [s].  ``make()`` returns a fresh ``(diagram, plant, context)``."""
    diagram_p, _, _ = make()
    lin = result.zero_dynamics.linearization
    n, m = lin.B.shape
    Q = np.eye(n) * 10.0 if Q is None else Q
    R = np.eye(m) if R is None else R
    K, _ = LinearQuadraticRegulator(lin.A, lin.B, Q, R)
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", diagram_p)
    ud = b.AddSystem(result.MakeFeedforwardSource())
    xd = b.AddSystem(result.MakeDesiredStateSource())
    mux = b.AddSystem(Multiplexer([n, n]))
    fb = b.AddSystem(MatrixGain(np.hstack([K, -K])))  # K x_d - K x
    add = b.AddSystem(Adder(2, m))
    b.Connect(xd.get_output_port(), mux.get_input_port(0))
    b.Connect(plant.GetOutputPort("state"), mux.get_input_port(1))
    b.Connect(mux.get_output_port(), fb.get_input_port())
    b.Connect(fb.get_output_port(), add.get_input_port(0))
    b.Connect(ud.get_output_port(), add.get_input_port(1))
    b.Connect(add.get_output_port(), plant.get_input_port(0))
    loggers = {"y": LogVectorOutput(plant.GetOutputPort("y"), b, 1e-3)}
    diagram = b.Build()
    t_a, t_b = result.window
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b + extra,
                          initial_state=result.x_d.value(t_a).ravel(), accuracy=accuracy,
                          integrator=integrator)
    return float(np.max(MaxTrackingError(log.times, log.data["y"], result.reference))), \
        log.runtime_s
