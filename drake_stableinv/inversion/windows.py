"""Preview windows: which zeros set them, and their length and samples for a few tolerances.

The default window is ``[t0 - ln(1/tol) / min Re(lambda_u), tf + ln(1/tol) / min |Re(lambda_s)|]``
with the slowest unstable eigenvalue of the zero dynamics at the start equilibrium and the slowest
stable one at the end equilibrium (:func:`_PreviewZerosOf` names them).  For the tolerances
:data:`TOLERANCES` the results record that window and the samples an inverse would need
(``info["tolerance_table"]``): on a uniform grid the window over the step
(:func:`_UniformTable`); for the nonlinear inverses see :mod:`drake_stableinv.inversion.tradeoff`.
"""

import math

import numpy as np

__all__ = ["TOLERANCES"]

#: The tolerances of the trade-off table.
TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


def _Slowest(eig, side):
    """``[re, im]`` (``im >= 0``) of the slowest unstable (``"pre"``) or stable (``"post"``)
    eigenvalue, or None."""
    eig = np.asarray(eig, dtype=complex)
    tol = 1e-8 * max(1.0, float(np.abs(eig).max()) if eig.size else 1.0)
    pick = eig[eig.real > tol] if side == "pre" else eig[eig.real < -tol]
    if not pick.size:
        return None
    v = pick[np.argmin(np.abs(pick.real))]
    return [float(v.real), float(abs(v.imag))]


def _PreviewZerosOf(eig_a, eig_b):
    """``{"preactuation": [re, im] or None, "postactuation": ...}``: the zeros that set the
    pre-actuation time (the slowest unstable one at the start equilibrium) and the post-actuation
    time (the slowest stable one at the end equilibrium)."""
    return {"preactuation": _Slowest(eig_a, "pre"), "postactuation": _Slowest(eig_b, "post")}


def _DefaultWindow(ref, lam_u, mu_s, tol):
    """The default window for ``tol``."""
    L = math.log(1.0 / tol)
    return (ref.t0 - (L / lam_u if math.isfinite(lam_u) else 0.0),
            ref.tf + (L / mu_s if math.isfinite(mu_s) else 0.0))


def _DistinctBreaks(ref):
    """The breaks of ``ref``, sorted and distinct (``np.unique``'s values, NaN dropped: no
    window contains it), as floats: what :func:`_UniformCount` takes, made once for all the
    tolerances of a table."""
    return sorted({b for b in np.asarray(ref.breaks(), dtype=float).ravel().tolist() if b == b})


def _UniformCount(lo, hi, breaks, step):
    """Nodes of the uniform grid of ``[lo, hi]`` (``_MakeTimeGrid``); ``breaks`` sorted and
    distinct (:func:`_DistinctBreaks`)."""
    pts = [lo] + [b for b in breaks if lo < b < hi] + [hi]
    return 1 + sum(max(1, math.ceil((b - a) / step - 1e-9)) for a, b in zip(pts[:-1], pts[1:],
                                                                             strict=True))


def _UniformTable(ref, lam_u, mu_s, step, extend=(0.0, 0.0)):
    """Rows ``{"tolerance", "window", "collocated_window", "samples"}`` of a uniform grid of
    ``step`` on the default window of each tolerance (lengthened by ``extend`` on each side, a
    solve window)."""
    rows = []
    breaks = _DistinctBreaks(ref)
    for tol in TOLERANCES:
        win = _DefaultWindow(ref, lam_u, mu_s, tol)
        lo, hi = win[0] - extend[0], win[1] + extend[1]
        rows.append({"tolerance": tol, "window": [float(win[0]), float(win[1])],
                     "collocated_window": [float(lo), float(hi)],
                     "samples": int(_UniformCount(lo, hi, breaks, step))})
    return rows


def _PreviewTable(report, tolerances):
    """Rows of :meth:`~drake_stableinv.inversion.analysis.ZeroDynamicsReport.preview_table`."""
    zeros = _PreviewZerosOf(report.eigenvalues, report.eigenvalues)
    rows = []
    for tol in tolerances:
        pre, post = report.preview_time(float(tol))
        rows.append({"tolerance": float(tol), "preactuation_s": pre, "postactuation_s": post,
                     "preview_zeros": zeros})
    return rows
