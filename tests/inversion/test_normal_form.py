"""The nonlinear normal form for outputs nonlinear in the state (drake_stableinv.inversion.normal_form):
against an independent model with the output as a coordinate, Jacobians against central
differences, the Lie derivatives against their closed form, moves the linear-output construction
refused, and the named error where the coordinates do not reach."""

import numpy as np
import pytest
from pydrake.systems.framework import ContinuousStateIndex, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

import drake_stableinv as dsi
from drake_stableinv.inversion.analysis import (
    LinearizeAt,
    ReportFromLinearization,
    SelectPorts,
    _ContextWithInputs,
)
from drake_stableinv.inversion.construction import MakeReferenceDynamics
from drake_stableinv.inversion.symbolic_model import SymbolicModelOf
from drake_stableinv.multibody import PointOutput
from drake_stableinv.trajectories import Cycloidal, SmoothReference
from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, LqrReplay, Problem
from tests.inversion.nonlinear_systems import CartPoleGain, Replay
from tests.inversion.normal_form_systems import PointCoordinateCartPole, ToCartCoordinates
from tests.systems import CartPole, CartPoleParams

# the SDF cart-pole's parameters (point mass 1 kg at 0.5 m, 10 kg cart, no friction); the tracked
# point 0.25 m up the pole
SDF = CartPoleParams(mc=10.0, mp=1.0, l=0.5, L=0.25, bc=0.0, sin_output=True)
REF = Cycloidal(0.0, 2.0, [0.0], [0.5])


def PointProblem():
    return Problem(lambda: LoadPlant(CART_POLE_URL), [PointOutput("Pole", "x", (0.0, 0.0, 0.25))],
                   {"PolePin": np.pi})


@pytest.mark.parametrize("method", ["sweep", "min_energy"])
def test_nonlinear_output_equals_the_output_as_a_coordinate(method):
    """y = x_c + L sin(theta) through the normal form (hand-written plant: symbolic Lie
    derivatives; Drake's MultibodyPlant: the mechanical variant) against the same cart-pole in the
    coordinates [p, theta], p the tracked point, where y = p is linear (the generic linear-output
    construction, no normal-form code)."""
    kw = dict(method=method, window=(-3.5, 5.5), time_step=5e-3)
    ref_sol = dsi.ComputeStableInverse(PointCoordinateCartPole(SDF), REF, **kw)
    hand = dsi.ComputeStableInverse(CartPole(SDF), REF, **kw)
    d, _, ctx = PointProblem()
    mbp = dsi.ComputeStableInverse(d, REF, context=ctx, **kw)
    assert ref_sol.info["reference_dynamics"] == "system"
    assert hand.info["reference_dynamics"] == "normal_form"
    assert mbp.info["reference_dynamics"] == "mechanical_output"
    t = np.linspace(-3.5, 5.5, 4001)
    u_ref = ref_sol.u_d.vector_values(t)
    scale = np.abs(u_ref).max()
    for res in (hand, mbp):
        assert np.abs(res.u_d.vector_values(t) - u_ref).max() < 1e-9 * scale  # measured 1.3e-11
    x_ref = ToCartCoordinates(SDF, ref_sol.x_d.vector_values(t))
    assert np.abs(hand.x_d.vector_values(t) - x_ref).max() < 1e-9


def test_lqr_replay_of_the_point_output_on_the_sdf_cart_pole():
    d, _, ctx = PointProblem()
    r = dsi.ComputeStableInverse(d, REF, context=ctx)
    assert r.method == "sweep" and r.info["reference_dynamics"] == "mechanical_output"
    err, _ = LqrReplay(PointProblem, r)
    assert err < 1e-6  # runge_kutta3 at 1e-6; measured 8.3e-9 m


def test_a_large_move_the_linear_output_construction_refused():
    """A 1 m move of y = x_c + L sin(theta) in 1.5 s (theta reaches 0.2 rad): exact tracking by
    the pre-stabilized replay (Approach I)."""
    plant = CartPole(CartPoleParams(sin_output=True))
    K = CartPoleGain(plant)
    ref = Cycloidal(0.0, 1.5, [0.0], [1.0])
    r = dsi.ComputeStableInverse(plant, ref, method="sweep", feedback=K)
    assert r.info["reference_dynamics"] == "normal_form"
    assert np.abs(r.x_samples[1]).max() > 0.15  # measured 0.199 rad
    assert Replay(plant, r, gain=K) < 1e-7
    with pytest.raises(ValueError, match="linear in the state"):
        dsi.ComputeStableInverse(plant, ref, method="sweep", reference_dynamics="system")


def _Construction(plant, context=None):
    u_port, y_port = SelectPorts(plant)
    lin = LinearizeAt(plant, context, u_port, y_port)
    report = ReportFromLinearization(lin)
    rd = MakeReferenceDynamics(plant, report, context, u_port, y_port, "auto", "auto")
    return rd, report


def _CheckJacobians(rd, Y, z, rtol):
    """Every Jacobian of ``rd.Evaluate`` against central differences."""
    ev = rd.Evaluate(Y, z, jacobian=True)
    p1, m, K = Y.shape
    flat = Y.reshape(p1 * m, K)
    for name_z, name_Y, field in (("zdot_z", "zdot_Y", "zdot"), ("u_z", "u_Y", "u"),
                                  ("x_z", "x_Y", "x")):
        h = 1e-6
        for j in range(z.shape[0]):
            dz = np.zeros_like(z)
            dz[j] = h
            fd = (getattr(rd.Evaluate(Y, z + dz), field) - getattr(rd.Evaluate(Y, z - dz), field))
            fd /= 2 * h
            got = getattr(ev, name_z)[:, :, j].T
            assert np.abs(got - fd).max() <= rtol * (1.0 + np.abs(fd).max()), (name_z, j)
        for j in range(p1 * m):
            dY = np.zeros_like(flat)
            dY[j] = h
            Yp, Ym = (flat + dY).reshape(Y.shape), (flat - dY).reshape(Y.shape)
            fd = (getattr(rd.Evaluate(Yp, z), field) - getattr(rd.Evaluate(Ym, z), field)) / (2 * h)
            got = getattr(ev, name_Y)[:, :, j].T
            assert np.abs(got - fd).max() <= rtol * (1.0 + np.abs(fd).max()), (name_Y, j)


def test_jacobians_of_both_constructions_match_central_differences():
    rng = np.random.default_rng(4)
    Y = REF.Derivatives(np.linspace(0.2, 1.8, 5), 2)
    rd, _ = _Construction(CartPole(SDF))
    assert rd.name == "normal_form"
    _CheckJacobians(rd, Y, 0.05 * rng.standard_normal((rd.num_states, 5)), 1e-6)
    d, _, ctx = PointProblem()
    rd, _ = _Construction(d, ctx)
    assert rd.name == "mechanical_output"
    _CheckJacobians(rd, Y, 0.05 * rng.standard_normal((rd.num_states, 5)), 1e-6)


def test_lie_derivatives_are_those_of_the_closed_form():
    plant = CartPole(SDF)
    u_port, y_port = SelectPorts(plant)
    ctx = _ContextWithInputs(plant, None)
    model = SymbolicModelOf(plant, ctx, u_port, y_port)
    xi, psi = model.LieDerivatives((2,))
    rng = np.random.default_rng(8)
    for _ in range(3):
        x = rng.standard_normal(4)
        env = dict(zip(model.x, x, strict=True))
        L = SDF.L
        assert xi[0].Evaluate(env) == pytest.approx(x[0] + L * np.sin(x[1]), abs=1e-14)
        assert xi[1].Evaluate(env) == pytest.approx(x[2] + L * np.cos(x[1]) * x[3], abs=1e-14)
    assert not model.XiIsAffine((2,)) and not model.IsAffine()


@TemplateSystem.define("SineOutput_")
def SineOutput_(T):
    class Impl(LeafSystem_[T]):
        """x1'' = u, x3' = -4 x3 + x1 (stable internal state), y = sin(x1): the coordinates do not
        reach |y| >= 1."""

        def _construct(self, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.DeclareContinuousState(3)
            self.DeclareVectorInputPort("u", 1)
            self.DeclareVectorOutputPort(
                "y", 1, lambda c, o: o.SetAtIndex(0, np.sin(c.get_continuous_state_vector()[0])),
                prerequisites_of_calc={self.all_state_ticket()})
            self.DeclareStateOutputPort("state", ContinuousStateIndex(0))

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            derivatives.get_mutable_vector().SetFromVector(np.array([x[1], u, -4.0 * x[2] + x[0]]))

    return Impl


def test_a_move_out_of_the_coordinates_is_a_named_error():
    plant = SineOutput_[None]()
    ok = dsi.ComputeStableInverse(plant, Cycloidal(0.0, 2.0, [0.0], [0.6]))
    assert ok.info["reference_dynamics"] == "normal_form"
    # y(x_d) = y_d to the tolerance of the solve for x (1e-12 (1 + |xi| + |z|))
    assert np.abs(np.sin(ok.x_samples[0]) - ok.reference.value(ok.times)[0]).max() < 1e-10
    over = SmoothReference([0.0, 1.0, 2.0], [0.0, 1.2, 0.5], order=2)  # y = 1.2 unreachable
    with pytest.raises(dsi.CoordinateChartError, match="not a local diffeomorphism") as err:
        dsi.ComputeStableInverse(plant, over)
    assert 0.3 < err.value.time < 1.7
