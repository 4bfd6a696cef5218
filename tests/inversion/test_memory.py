"""What the inverses keep between calls goes with its system: once the caller drops a system
(and the results made from it), it is freed.  Before, weak-keyed tables held values that referred
back to their keys (a mechanical view holds its plant, a compiled program its evaluator's system),
so every system ever inverted stayed alive for the life of the process."""

import gc
import weakref

import numpy as np
import pytest

import drake_stableinv as dsi
from drake_stableinv.multibody import PointOutput
from drake_stableinv.robots import FlexibleJointPlant
from drake_stableinv.trajectories import Cycloidal
from tests.inversion.multibody_systems import CART_POLE_URL, LoadPlant, Problem
from tests.inversion.test_multibody import MatrixGainDiagram

REF = Cycloidal(0.0, 2.0, [0.0], [0.5])


def _CartPole(output):
    return Problem(lambda: LoadPlant(CART_POLE_URL), [output], {"PolePin": np.pi})


def _Inverted(make, ref, **kwargs):
    """Weak references to the systems of one inverse, the caches they hold, and the result."""
    system, *parts = make()
    context = parts[-1] if parts else None
    first = dsi.ComputeStableInverse(system, ref, context=context, **kwargs)
    kept = {k for k in vars(system) if k.startswith("_drake_stableinv")}
    second = dsi.ComputeStableInverse(system, ref, context=context, **kwargs)
    np.testing.assert_array_equal(first.u_d.vector_values([0.3, 1.1]),
                                  second.u_d.vector_values([0.3, 1.1]))
    return [weakref.ref(system)] + [weakref.ref(p) for p in parts[:-1]], kept


@pytest.mark.parametrize("case", ["cart (MultibodyPlant view)", "point on the pole (normal form)",
                                  "flexible joint (symbolic program)", "plant and MatrixGain"])
def test_an_inverted_system_is_freed_with_its_caches(case):
    if case.startswith("plant and"):
        make, ref, kwargs = MatrixGainDiagram, REF, {}
    elif case.startswith("flexible"):
        make = lambda: (FlexibleJointPlant(),)  # noqa: E731
        ref = Cycloidal(0.0, 1.0, [0.0], [0.5])
        kwargs = {"method": "sweep"}
    else:
        output = "CartSlider" if case.startswith("cart") else PointOutput(
            "Pole", "x", (0.0, 0.0, 0.25))
        make, ref, kwargs = (lambda: _CartPole(output)), REF, {}
    refs, kept = _Inverted(make, ref, **kwargs)
    assert kept, "the second call reused nothing kept on the system"
    gc.collect()
    alive = [r() is not None for r in refs]
    assert not any(alive), f"{case}: systems still alive after the caller dropped them: {alive}"


def test_a_failed_build_is_kept_and_raised_again_without_its_frames():
    from drake_stableinv.inversion._reuse import _PerObject

    class Holder:
        pass

    calls = []

    def build():
        calls.append(1)
        raise ValueError("does not convert to Expression", 7)

    obj = Holder()
    for _ in range(3):
        with pytest.raises(ValueError, match="does not convert") as info:
            _PerObject(obj, "k", build, failures=(ValueError,))
        assert info.value.args == ("does not convert to Expression", 7)
    assert len(calls) == 1
    # other exceptions are not kept: the next call builds again
    def other():
        calls.append(2)
        raise KeyError("transient")

    for _ in range(2):
        with pytest.raises(KeyError):
            _PerObject(obj, "j", other, failures=(ValueError,))
    assert calls.count(2) == 2
    assert _PerObject(obj, "j", lambda: 5) == 5
