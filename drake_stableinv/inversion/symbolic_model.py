"""A Drake system as ``Expression``: ``xdot = F(x, u)``, ``y = h(x)``, its Lie derivatives, and
whether it is affine.

:func:`SymbolicModelOf` converts a system with ``ToSymbolic()`` (other inputs and parameters from
the context) and evaluates its dynamics and output with symbolic state and input.  From there:

- :meth:`SymbolicModel.IsAffine`: exactly affine in ``(x, u)`` (every expression a polynomial of
  total degree at most one), so that the exact linear inverse applies (``method="auto"``);
- :meth:`SymbolicModel.LieDerivatives`: the normal-form coordinates (2.14)
  ``xi = (h_i, L_f h_i, .., L_f^(r_i - 1) h_i)`` and ``y^(r) = psi(x, u) = L_f^r h + L_g L_f^(r-1)
  h u`` (2.17), with ``f(x) = F(x, 0)`` for a control-affine system;
- :meth:`SymbolicModel.XiIsAffine`: whether those ``xi`` are affine in ``x`` (then the cheaper
  :class:`~drake_stableinv.inversion.reference_dynamics.SystemReferenceDynamics` applies).
"""


import numpy as np
from pydrake.symbolic import Expression, Jacobian, MakeVectorVariable, Polynomial, Variables

from drake_stableinv.inversion._inputs import FixAllInputsFrom
from drake_stableinv.inversion.codegen import _AsExpressions, _CheckTreeSize

__all__ = ["SymbolicModel", "SymbolicModelOf"]


class SymbolicModel:
    """``F(x, u)`` and ``h(x, u)`` of a system as Expressions.

    Parameters
    ----------
    x, u : ndarray of pydrake.symbolic.Variable
        The state and the inversion input.
    F : (n,) ndarray of Expression
        ``xdot``.
    h : (p,) ndarray of Expression
        The output.

    Attributes
    ----------
    x, u : (n,), (m,) ndarray of pydrake.symbolic.Variable
        The state and the inversion input.
    F : (n,) ndarray of Expression
        ``xdot``.
    h : (p,) ndarray of Expression
        The output.
    """

    def __init__(self, x, u, F, h):
        self.x, self.u, self.F, self.h = x, u, F, h
        self._lie = {}

    def _Degree(self, e, variables):
        if not e.is_polynomial():
            return np.inf
        return Polynomial(e, variables).TotalDegree()

    def IsAffine(self) -> bool:
        """Whether ``F`` and ``h`` are polynomials of total degree <= 1 in ``(x, u)``.

        Returns
        -------
        bool
        """
        variables = Variables(np.concatenate([self.x, self.u]))
        return all(self._Degree(e, variables) <= 1 for e in np.concatenate([self.F, self.h]))

    def LieDerivatives(self, relative_degree):
        """``(xi, psi)``: the Lie derivatives of the outputs along ``f(x) = F(x, 0)``.

        Parameters
        ----------
        relative_degree : sequence of int
            ``r_i`` per output.

        Returns
        -------
        xi : (sum(r),) ndarray of Expression
            ``L_f^k h_i``, ``k < r_i``, ordered as (2.14).
        psi : (m,) ndarray of Expression
            ``dL_f^(r_i - 1) h_i / dx F(x, u)``, the ``y_i^(r_i)`` of (2.17).
        """
        key = tuple(int(k) for k in relative_degree)
        if key not in self._lie:
            zero = {var: Expression(0.0) for var in self.u}
            with np.errstate(all="ignore"):  # spurious floating-point flags of ufuncs on Expression
                f = np.array([e.Substitute(zero) for e in self.F], dtype=object)
                xi, psi = [], []
                for i, ri in enumerate(key):
                    phi = self.h[i]
                    for k in range(ri):
                        xi.append(phi)
                        grad = Jacobian(np.array([phi]), self.x)[0]
                        if k < ri - 1:
                            phi = _Dot(grad, f)
                        else:
                            psi.append(_Dot(grad, self.F))
            self._lie[key] = (np.array(xi, dtype=object), np.array(psi, dtype=object))
        return self._lie[key]

    def XiIsAffine(self, relative_degree) -> bool:
        """Whether every ``xi`` of :meth:`LieDerivatives` is affine in ``x`` and the outputs do
        not depend on ``u``.

        Parameters
        ----------
        relative_degree : sequence of int

        Returns
        -------
        bool
        """
        xi, _ = self.LieDerivatives(relative_degree)
        variables = Variables(self.x)
        u_ids = {var.get_id() for var in self.u}
        for e in xi:
            if any(var.get_id() in u_ids for var in e.GetVariables()):
                return False
            if self._Degree(e, variables) > 1:
                return False
        return True


def _Dot(a, b):
    """``sum_j a_j b_j`` of Expressions, skipping exact zeros."""
    out = Expression(0.0)
    for aj, bj in zip(a, b, strict=True):
        if aj.EqualTo(Expression(0.0)) or (isinstance(bj, Expression) and bj.EqualTo(Expression(0.0))):
            continue
        out = out + aj * bj
    return out


def SymbolicModelOf(system, context, u_port, y_port, allow_multibody=False):
    """The :class:`SymbolicModel` of ``system`` (cached per system, ports and context values), or
    None when it does not convert to Expression or its expressions are too large.

    Parameters
    ----------
    system : System
    context : Context
        Parameters and the values of the other inputs (with every vector input fixed).
    u_port, y_port : InputPort, OutputPort
    allow_multibody : bool
        Also convert a system that contains a ``MultibodyPlant`` (default False: its symbolic
        forward dynamics holds the inverse of the mass matrix and can take very long to build;
        the mechanical constructions handle such plants).

    Returns
    -------
    SymbolicModel or None
    """
    from drake_stableinv.inversion._reuse import _PerObject
    from drake_stableinv.inversion.evaluation import _ContextKey
    from drake_stableinv.inversion.mechanical_view import FindMultibodyPlants

    if not allow_multibody and FindMultibodyPlants(system):
        return None
    key = (u_port.get_index(), y_port.get_index(), _ContextKey(system, context))
    return _PerObject(system, ("symbolic", key), lambda: _Build(system, context, u_port, y_port))


def _Build(system, context, u_port, y_port):
    n = system.num_continuous_states()
    m = u_port.size()
    try:
        sym = system.ToSymbolic()
        ctx = sym.CreateDefaultContext()
        FixAllInputsFrom(system, context, sym, ctx)
        ctx.SetTimeStateAndParametersFrom(context)
        x = MakeVectorVariable(n, "x")
        u = MakeVectorVariable(m, "u")
        ctx.SetContinuousState(_AsExpressions(x))
        sym.get_input_port(u_port.get_index()).FixValue(ctx, _AsExpressions(u))
        with np.errstate(all="ignore"):
            F = _AsExpressions(sym.EvalTimeDerivatives(ctx).CopyToVector())
            h = _AsExpressions(sym.get_output_port(y_port.get_index()).Eval(ctx))
        _CheckTreeSize(np.concatenate([F, h]))
    except (RuntimeError, ValueError, TypeError):
        return None
    allowed = {var.get_id() for var in np.concatenate([x, u])}
    for e in np.concatenate([F, h]):
        if any(var.get_id() not in allowed for var in e.GetVariables()):
            return None  # e.g. a time-varying system: not what the inverses handle symbolically
    return SymbolicModel(x, u, F, h)
