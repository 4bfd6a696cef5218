"""Evaluation of a model at many samples: batch hooks, compiled symbolic equations and per-sample
AutoDiff give the same inverse.
"""

import numpy as np

import drake_stableinv as dsi
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.nonlinear_systems import MASS_REF, Grid, RelDiff
from tests.systems import CartPole, CartPoleParams, TwoMassParams, TwoMassPlant


def test_min_energy_evaluation_paths_agree():
    """Batch hook (finite-difference Jacobians), compiled symbolic dynamics (symbolic Jacobians)
    and per-sample AutoDiff through a Drake context give the same inverse."""
    ref = Cycloidal(0.0, 1.5, [0.0], [0.5])
    plain = CartPole(CartPoleParams(), False)
    hooks = dsi.ComputeStableInverse(CartPole(CartPoleParams(), True), ref, method="min_energy",
                                     time_step=1e-2)
    sym = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=1e-2)
    ad = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=1e-2,
                                  fast_path="none")
    assert (hooks.info["fast_path"], sym.info["fast_path"], ad.info["fast_path"]) == (
        "hooks", "symbolic", "none")
    assert ad.iterations <= 6
    for r in (sym, ad):
        assert np.abs(hooks.u_samples - r.u_samples).max() < 1e-9 * np.abs(hooks.u_samples).max()


def test_per_sample_paths_match_batch_hooks():
    """Without the batch hooks (compiled symbolic M and c; AutoDiff through MassMatrix /
    BiasTerm) the methods give the same inverse."""
    ref = Cycloidal(0.0, 2.0, [0.0], [0.8])
    hooks = TwoMassPlant(TwoMassParams(), True)
    plain = TwoMassPlant(TwoMassParams(), False)
    a = dsi.ComputeStableInverse(hooks, ref, method="sweep", time_step=2e-2)
    b = dsi.ComputeStableInverse(plain, ref, method="sweep", time_step=2e-2, fast_path="none")
    s = dsi.ComputeStableInverse(plain, ref, method="sweep", time_step=2e-2)
    assert (a.info["fast_path"], b.info["fast_path"], s.info["fast_path"]) == (
        "hooks", "none", "symbolic")
    for r in (b, s):
        assert np.abs(a.u_samples - r.u_samples).max() < 1e-9 * np.abs(a.u_samples).max()
    c = dsi.ComputeStableInverse(plain, ref, method="min_energy", time_step=2e-2,
                                 reference_dynamics="mechanical", fast_path="none")
    assert c.info["reference_dynamics"] == "mechanical"
    assert RelDiff(a, c, Grid(a, c)) < 1e-6


def test_system_path_of_a_mechanical_plant_solves_m_numerically():
    """Without batch hooks, the generic 'system' construction of a MechanicalModel compiles only
    M(q) and c(q, v) (not the symbolic inverse of M) and equals the mechanical construction; on the
    12-state two-link arm it finishes in seconds."""
    import time

    from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams

    plain = TwoMassPlant(TwoMassParams(), False)
    a = dsi.ComputeStableInverse(plain, MASS_REF, method="min_energy", time_step=2e-2)
    assert (a.info["reference_dynamics"], a.info["fast_path"]) == ("system", "symbolic")
    b = dsi.ComputeStableInverse(plain, MASS_REF, method="sweep", time_step=2e-2)
    assert RelDiff(a, b, Grid(a, b)) < 1e-6
    arm = FlexibleArm(TwoLinkParams().ToArmParams())
    ref = Cycloidal(0.0, 1.0, [0.0, 0.0], [0.2, 0.2])
    start = time.perf_counter()
    gen = dsi.ComputeStableInverse(arm, ref, method="min_energy", time_step=1e-2)
    elapsed = time.perf_counter() - start
    assert (gen.info["reference_dynamics"], gen.info["fast_path"]) == ("system", "symbolic")
    mech = dsi.ComputeStableInverse(arm, ref, method="sweep", time_step=1e-2)
    assert RelDiff(gen, mech, Grid(gen, mech)) < 1e-6
    assert elapsed < 30.0  # it did not finish before (symbolic M^-1, then its Jacobian)
