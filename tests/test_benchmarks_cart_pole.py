"""The MultibodyPlant cart-pole of ``benchmarks/run.py`` (issue 17): its closed-form CasADi
dynamics against Drake's own ``EvalTimeDerivatives`` (the shipped SDF and a changed one, so the
parameters are the plant's, not copied), and its stabilized replay.  The cart-pole's CasADi race
itself runs in ``tests/test_benchmarks_smoke.py`` (``run.py --tiny``)."""

import dataclasses
import math

import numpy as np
import pytest

from benchmarks.cart_pole import CartPoleParams, LoadCartPole
from benchmarks.casadi_collocation import CasadiAvailable, CheckDynamics

needs_casadi = pytest.mark.skipif(not CasadiAvailable(),
                                  reason="casadi (the optional bench extra) is not installed")

#: The shipped SDF with other masses, a pole 0.8 m long with its own rotational inertia, the
#: center of mass off the pole's axis, and damping on both joints (values of this test, not of
#: the code under test).
CHANGED_SDF = """<?xml version="1.0"?>
<sdf version="1.7">
  <model name="CartPole">
    <link name="Cart">
      <inertial><mass>3.0</mass>
        <inertia><ixx>1e-3</ixx><iyy>1e-3</iyy><izz>1e-3</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>
        </inertia></inertial>
    </link>
    <link name="Pole">
      <pose>0 0 -0.8 0 0 0</pose>
      <inertial><pose>0.05 0 0.3 0 0 0</pose><mass>0.4</mass>
        <inertia><ixx>0.03</ixx><iyy>0.03</iyy><izz>1e-3</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>
        </inertia></inertial>
    </link>
    <joint name="CartSlider" type="prismatic">
      <parent>world</parent><child>Cart</child>
      <axis><xyz>1.0 0.0 0.0</xyz><dynamics><damping>0.7</damping></dynamics></axis>
    </joint>
    <joint name="PolePin" type="revolute">
      <pose>0 0 0.8 0 0 0</pose>
      <parent>Cart</parent><child>Pole</child>
      <axis><xyz>0.0 -1.0 0.0</xyz><limit><effort>0</effort></limit>
        <dynamics><damping>0.05</damping></dynamics></axis>
    </joint>
  </model>
</sdf>
"""


def test_parameters_are_read_from_the_plant():
    p = CartPoleParams.FromPlant(LoadCartPole())
    # cart_pole.sdf: cart 10 kg, a 1 kg point mass 0.5 m below the pin at theta = 0
    assert (p.cart_mass, p.pole_mass, p.com_x, p.com_z) == (10.0, 1.0, 0.0, -0.5)
    assert p.pole_inertia < 1e-15 and p.gravity == 9.81
    assert (p.slider_sign, p.pin_sign, p.slider_damping, p.pin_damping) == (1.0, -1.0, 0.0, 0.0)
    q = CartPoleParams.FromPlant(LoadCartPole(CHANGED_SDF))
    assert (q.cart_mass, q.pole_mass) == (3.0, 0.4)
    assert q.com_x == pytest.approx(0.05) and q.com_z == pytest.approx(0.3 - 0.8)
    assert q.pole_inertia == pytest.approx(0.03)  # iyy: about the pin axis
    assert (q.slider_damping, q.pin_damping) == (0.7, 0.05)


def test_a_plant_that_is_not_the_planar_cart_pole_is_refused():
    from tests.inversion.multibody_systems import ACROBOT_URL, LoadPlant

    with pytest.raises(ValueError, match="prismatic"):
        CartPoleParams.FromPlant(LoadPlant(ACROBOT_URL), slider="shoulder", pin="elbow")
    tilted = CHANGED_SDF.replace("<xyz>0.0 -1.0 0.0</xyz>", "<xyz>0.0 -0.6 0.8</xyz>")
    with pytest.raises(ValueError, match="axis must be world y"):
        CartPoleParams.FromPlant(LoadCartPole(tilted))


@needs_casadi
@pytest.mark.parametrize("sdf", [None, CHANGED_SDF], ids=["shipped", "changed"])
def test_closed_form_dynamics_are_the_plants(sdf):
    """The CasADi SX model equals the MultibodyPlant's time derivatives to round-off, at random
    states (any pole angle, fast) and inputs."""
    from benchmarks.cart_pole import CasadiCartPole
    from drake_stableinv.multibody import MakeMultibodyInversionDiagram, MultibodyStartContext

    plant = LoadCartPole(sdf)
    diagram = MakeMultibodyInversionDiagram(plant, ["CartSlider"])
    # the changed pole's center of mass is off its axis: upright is no equilibrium; the check
    # only needs the states around this one
    context = MultibodyStartContext(diagram, plant, {"PolePin": 3.0}, hold=False)
    model = CasadiCartPole(CartPoleParams.FromPlant(plant))
    for spread, seed in ((0.3, 0), (3.0, 1)):  # near the upright rest, and far from it
        err = CheckDynamics(diagram, context, num_points=40, seed=seed, dynamics=model,
                            input_port="actuation", spread=spread)
        assert err < 1e-12, (spread, err)


def test_the_open_loop_unstable_cart_pole_is_replayed_around_its_own_state():
    """The stable inverse replayed with the LQR around its own x_d tracks to its accuracy; the
    same input open loop does not (the upright pole diverges like e^(4.65 t) over 10 s), and a
    replay without the state trajectory is refused."""
    import drake_stableinv as dsi
    from benchmarks.run import MakeRobot, Replay

    robot = MakeRobot("cart-pole")
    res = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                   output_port_index="y")
    window = res.window
    x0 = res.x_d.value(window[0]).ravel()
    err, _ = Replay(robot, res.u_d, x0, window, accuracy=1e-9, period=0.02, x_traj=res.x_d)
    assert err < 1e-6, err
    with pytest.raises(ValueError, match="needs the solution's state trajectory"):
        Replay(robot, res.u_d, x0, window)
    open_loop = dataclasses.replace(robot, replay_gain=None)
    err_open, _ = Replay(open_loop, res.u_d, x0, window, accuracy=1e-9, period=0.02)
    assert not math.isfinite(err_open) or err_open > 1e-3, err_open
    assert np.isfinite(err)
