"""Equilibria of the reference dynamics at rest, and the rates of their zero dynamics.

Where the reference output rests at ``y``, the equilibria of the internal state solve
``Phi(Y_rest(y), z) = 0`` (the zero dynamics (2.28) at rest).  The start equilibrium is the
context's state; the end equilibrium of a move to ``yf`` is the one on the branch of equilibria
connected to it, followed from ``y0`` to ``yf`` by continuation in the output (a direct Newton
solve could land on another branch, e.g. a pendulum hanging down).  The eigenvalues of the
zero dynamics linearized there set the preview windows and the sample step of the inverse.
"""

import numpy as np

from drake_stableinv.exceptions import ConvergenceError
from drake_stableinv.inversion.newton import _Fmt

__all__ = []


def _RestStack(rd, y):
    """The reference-derivative stack ``(p+1, m, 1)`` of the output at rest at ``y``."""
    Y = np.zeros((rd.max_order + 1, rd.num_inputs, 1))
    Y[0, :, 0] = y
    return Y


def _Rates(A):
    """``(eigenvalues, slowest unstable rate, slowest stable rate |Re|, imaginary-axis ones)``."""
    ev = np.linalg.eigvals(A) if A.size else np.zeros(0, dtype=complex)
    re = ev.real
    tol = 1e-8 * max(1.0, float(np.max(np.abs(ev))) if A.size else 1.0)  # as ReportFromLinearization
    lam_u = float(re[re > tol].min()) if np.any(re > tol) else np.inf
    mu_s = float((-re[re < -tol]).min()) if np.any(re < -tol) else np.inf
    return ev, lam_u, mu_s, ev[np.abs(re) <= tol]


def _FindEquilibrium(rd, y, y_guess, z_guess, u_guess, context):
    """Equilibrium ``Phi(rest at y, z) = 0`` connected to ``z_guess`` (an equilibrium for the output
    ``y_guess``) by continuation in the output (damped Newton at each step); a direct Newton solve
    at ``y`` is taken instead when the straight segment to it consists of equilibria
    (:func:`_OnStraightBranch`: the continuation would end there too).  Returns ``(z,
    evaluation with Jacobians)``."""
    if np.size(z_guess) == 0:  # no zero dynamics: the equilibrium is fixed by y alone
        z0 = np.zeros(0)
        return z0, rd.Evaluate(_RestStack(rd, y), z0[:, None], jacobian=True,
                               u_guess=np.asarray(u_guess, dtype=float)[:, None])
    y = np.asarray(y, dtype=float)
    y_guess = np.asarray(y_guess, dtype=float)
    z, u = np.asarray(z_guess, dtype=float), np.asarray(u_guess, dtype=float)
    out = _SolveEquilibrium(rd, y, z, u)  # a direct Newton solve, kept if the straight branch holds
    if not np.array_equal(y, y_guess) and (
            out is None or not _OnStraightBranch(rd, y, y_guess, z, out[0], u)):
        out = _FollowBranch(rd, y, y_guess, z, u)
    if out is None:
        raise ConvergenceError(
            f"{context}: no equilibrium of the zero dynamics found for y = {_Fmt(y)} (Newton from "
            "the start equilibrium failed)")
    return out


def _FollowBranch(rd, y, y_guess, z, u):
    """Continuation from the equilibrium ``z`` at ``y_guess`` to ``y``, with a secant predictor
    and step halving: ``(z, evaluation)`` at ``y``, or None."""
    s, ds = 0.0, 1.0 / 8
    dz_ds = None
    out = None
    while s < 1.0:
        ds = min(ds, 1.0 - s)
        pred = z if dz_ds is None else z + ds * dz_ds
        res = _SolveEquilibrium(rd, y_guess + (s + ds) * (y - y_guess), pred, u,
                                final=s + ds >= 1.0)
        if res is None:
            ds *= 0.5
            if ds < 1e-4:
                return None
            continue
        z_new, ev = res
        dz_ds = (z_new - z) / ds
        z, u, s = z_new, ev.u[:, 0], s + ds
        out = res
        ds = min(2.0 * ds, 1.0 / 8)
    return out


def _SolveEquilibrium(rd, yt, z, u, final=True):
    """Damped Newton for ``Phi(rest at yt, z) = 0`` from ``z`` (to 1e-13, or 1e-9 for an
    intermediate point of a continuation): ``(z, evaluation with Jacobians)`` or None."""
    Yt = _RestStack(rd, yt)
    ev = rd.Evaluate(Yt, z[:, None], jacobian=True, u_guess=u[:, None])
    tol = 1e-13 if final else 1e-9  # intermediate points only predict the next one
    for _ in range(60):
        res = ev.zdot[:, 0]
        scale = 1.0 + float(np.abs(z).max())
        if not (np.all(np.isfinite(res)) and np.all(np.isfinite(ev.zdot_z))):
            return None
        if float(np.abs(res).max()) <= tol * scale:
            break
        try:
            step = np.linalg.solve(ev.zdot_z[0], -res)
        except np.linalg.LinAlgError:
            return None
        if float(np.abs(step).max()) <= 1e-13 * scale:  # converged to round-off
            break
        alpha = 1.0
        for _ in range(20):
            zt = z + alpha * step
            evt = rd.Evaluate(Yt, zt[:, None], jacobian=True, u_guess=ev.u)
            nt = np.linalg.norm(evt.zdot)
            if np.isfinite(nt) and (nt <= (1 - 1e-4 * alpha) * np.linalg.norm(res)
                                    or nt <= 1e-13 * scale):
                break
            alpha *= 0.5
        else:
            return None
        z, ev = zt, evt
        if alpha * float(np.abs(step).max()) <= 1e-15 * scale:
            break
    else:
        return None
    if not final or not getattr(rd, "jacobian_uses_u_guess", True):
        return z, ev  # an intermediate point, or Jacobians that do not depend on u_guess
    # Jacobian at the converged input (matters for the AutoDiff construction)
    return z, rd.Evaluate(Yt, z[:, None], jacobian=True, u_guess=ev.u)


def _OnStraightBranch(rd, y, y_guess, z_guess, z, u, steps=8):
    """Whether the segment from the equilibrium ``z_guess`` (output ``y_guess``) to the
    equilibrium ``z`` (output ``y``) consists of equilibria, at the ``steps`` points the
    continuation of :func:`_FindEquilibrium` visits first (to its intermediate tolerance).

    Then that continuation, whose secant predictor is exact on a straight branch, would end at
    ``z`` too: one evaluation of all the points replaces its ``steps`` Newton solves (e.g. at
    rest the deflections are zero for every joint angle, so ``z`` is affine in ``y``)."""
    s = np.arange(1, steps) / steps
    Y = np.zeros((rd.max_order + 1, rd.num_inputs, s.size))
    Y[0] = y_guess[:, None] + s[None, :] * (y - y_guess)[:, None]
    Z = z_guess[:, None] + s[None, :] * (z - z_guess)[:, None]
    ev = rd.Evaluate(Y, Z, jacobian=False, u_guess=np.repeat(u[:, None], s.size, axis=1))
    res = np.abs(ev.zdot).max(axis=0)
    scale = 1.0 + np.abs(Z).max(axis=0)
    return bool(np.all(np.isfinite(res)) and np.all(res <= 1e-9 * scale))
