"""The thesis's Tables 6.2 (open loop) and 6.3 (closed loop) at ``theta = [0, 90 deg]``, ours beside them."""

import dataclasses

import numpy as np

from drake_stableinv.chapters._common import Pairs
from drake_stableinv.robots.flexible_arm import FlexibleArmParams, LinearizeAtRest

#: The equilibrium of the thesis's Tables 6.2 / 6.3 and zero-dynamics analysis, ``y = [0, 90 deg]``.
THESIS_EQUILIBRIUM = (0.0, np.pi / 2)
#: Table 6.2 as printed (conjugate pairs; the thesis prints "+" for both members of a pair twice).
THESIS_TABLE_6_2 = (
    0j, 0j, 0j, 0j,
    -16.2886 + 4.7029j, -16.2886 - 4.7029j, -0.2219 + 0.6581j, -0.2219 - 0.6581j,
    -42.6746 + 81.9378j, -42.6746 - 81.9378j, -0.6345 + 11.2469j, -0.6345 - 11.2469j,
)
#: Table 6.3 as printed.
THESIS_TABLE_6_3 = (
    -43.8221 + 81.2408j, -43.8221 - 81.2408j, -16.3544 + 54.6808j, -16.3544 - 54.6808j,
    -0.9070 + 11.6319j, -0.9070 - 11.6319j, -1.7529 + 5.8291j, -1.7529 - 5.8291j,
    -1.4119 + 1.0185j, -1.4119 - 1.0185j, -0.2608 + 0.6814j, -0.2608 - 0.6814j,
)
_TABLES_NOTE = (
    "Tables 6.2 and 6.3 do not reproduce from Table 6.1 under any reading we tried (relative or "
    "absolute theta2, parameter swaps, dropped terms; DESIGN.md section 4). With C = alpha_d K "
    "every damped pair of the open loop satisfies Re = -alpha_d |lambda|^2 / 2 (ours do, to "
    "machine precision); the printed -16.2886+-4.7029j and -0.2219+-0.6581j only do so if read "
    "as +-54.7029j and +-6.6581j (OCR). Table 6.1's parameters give undamped frequencies 79.45, "
    "46.25, 9.43, 5.56 rad/s; the printed tables imply about 92.4, 57.1, 11.3, 6.66 rad/s, i.e. "
    "a different (unstated) arm. Ours are computed at theta = [0, 90 deg], q = 0 with the "
    "parameters and gains of this run."
)


def _RestPositions(params, y):
    """``q`` at rest with the tip angles ``y``: ``theta = y``, undeflected."""
    q = np.zeros(params.num_positions)
    q[:params.num_links] = np.asarray(y, dtype=float)
    return q


def _Sorted(ev):
    ev = np.asarray(ev, dtype=complex)
    return ev[np.lexsort((ev.imag, ev.real))]


def OpenLoopEigenvalues(params: FlexibleArmParams, y) -> np.ndarray:
    """Eigenvalues of the forward dynamics (6.29) linearized at rest (Table 6.2).

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        The equilibrium, ``theta = y``, ``q = 0`` [rad].

    Returns
    -------
    (2 n,) complex ndarray
        Sorted by real part, then imaginary part [1/s].
    """
    A, _, _ = LinearizeAtRest(params, _RestPositions(params, y))
    return _Sorted(np.linalg.eigvals(A))


def ClosedLoopEigenvalues(params: FlexibleArmParams, y, K) -> np.ndarray:
    """Eigenvalues of ``A - B K`` linearized at rest (Table 6.3 for the PD law (6.69)).

    The linearization of both the Approach II loop and the computed-torque loop (6.71), whose
    feedforward does not depend on the state.

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        The equilibrium, ``theta = y``, ``q = 0`` [rad].
    K : (N, 2 n) array_like
        State gain, ``u = -K x`` (e.g. :meth:`TwoLinkGains.StateGain`).

    Returns
    -------
    (2 n,) complex ndarray
        Sorted by real part, then imaginary part [1/s].
    """
    A, B, _ = LinearizeAtRest(params, _RestPositions(params, y))
    return _Sorted(np.linalg.eigvals(A - B @ np.asarray(K, dtype=float)))


def _Match(ours, theirs):
    """Pair each of ``theirs`` with the nearest unused of ``ours``: ``[[theirs, ours], ...]``."""
    pool = list(np.asarray(ours, dtype=complex))
    rows = []
    for z in theirs:
        k = int(np.argmin([abs(z - w) for w in pool]))
        rows.append((complex(z), complex(pool.pop(k))))
    return rows


def ThesisTables(params: FlexibleArmParams, gains) -> dict:
    """Ours beside the thesis's Tables 6.2 (open loop) and 6.3 (closed loop, PD (6.69)), at
    ``theta = [0, 90 deg]``, ``q = 0``.

    Parameters
    ----------
    params : FlexibleArmParams
        The arm (e.g. ``TwoLinkParams().ToArmParams()``).
    gains : TwoLinkGains
        Its ``Kp``, ``Kd`` close the loop of Table 6.3.

    Returns
    -------
    dict
        ``{"table_6_2": {"thesis", "ours", "undamped_frequencies"}, "table_6_3": {"thesis",
        "ours", "gains"}, "note"}`` with eigenvalues as ``[[re, im], ...]`` [1/s], ours sorted by
        real part.
    """
    y = THESIS_EQUILIBRIUM
    ol = OpenLoopEigenvalues(params, y)
    cl = ClosedLoopEigenvalues(params, y, gains.StateGain(params.num_positions))
    undamped = OpenLoopEigenvalues(dataclasses.replace(params, alpha_d=0.0), y)
    w = np.sort(np.abs(undamped.imag[undamped.imag > 1e-9]))
    return {
        "equilibrium_theta": list(y),
        "table_6_2": {"thesis": Pairs(THESIS_TABLE_6_2), "ours": Pairs(ol),
                      "undamped_frequencies": [float(v) for v in w]},
        "table_6_3": {"thesis": Pairs(THESIS_TABLE_6_3), "ours": Pairs(cl),
                      "gains": {"Kp": [list(r) for r in gains.Kp],
                                "Kd": [list(r) for r in gains.Kd]}},
        "note": _TABLES_NOTE,
    }
