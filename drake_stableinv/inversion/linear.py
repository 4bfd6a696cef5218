"""Exact stable inverse of a continuous-time LTI system (thesis Sec. 2.2 for the linear case).

For ``xdot = A x + B u``, ``y = C x`` with a vector relative degree, the reference dynamics is
``eta' = A_zd eta + E w(t)`` with ``w = [xi_d; y_d^(r)]`` (see :mod:`.analysis`).  The zero
dynamics is split by an ordered real Schur decomposition and a Sylvester equation into
``z_s' = A_s z_s + E_s w`` (integrated forward from the start equilibrium at ``t_a``) and
``z_u' = A_u z_u + E_u w`` (integrated backward from the end equilibrium at ``t_b``), the
boundary conditions (2.30) / (A.6)-(A.9) for a move whose first derivative has compact support.

The discretization is exact: on each step ``w`` is its Taylor polynomial of degree ``p`` at the
step start (exact for piecewise-polynomial references of degree ``<= p``; otherwise the error is
``O(h^(p+1))``), and the step map is one matrix exponential of an augmented matrix (Van Loan), so
no Runge-Kutta error enters.  Outside ``[t0, tf]`` the reference is at rest, the tails are the
closed-form decays ``exp(A_u (t - t0))`` / ``exp(A_s (t - tf))``, and the window check is exact.
"""

import math
import time as _time

import numpy as np
import scipy.linalg
import scipy.signal

from drake_stableinv._limits import CheckSampleBudget
from drake_stableinv.exceptions import PreviewWindowError
from drake_stableinv.inversion.analysis import ZeroDynamicsReport, _NotHyperbolic
from drake_stableinv.inversion.result import StableInverseResult, _HermiteFromSamples
from drake_stableinv.inversion.verification import VerifyLinearInverse
from drake_stableinv.inversion.windows import _PreviewZerosOf, _UniformTable
from drake_stableinv.trajectories import CheckReferenceSmoothness, _EndJumps, _LeftEpsilon

__all__ = ["ComputeLinearStableInverse"]


def _CheckRestToRest(ref, max_order: int):
    """``ReferenceSmoothnessError`` (a ``ValueError``) unless ``y_d^(k)``, ``1 <= k < max_order``,
    vanishes at ``t0`` and ``tf`` and ``y_d^(k)``, ``k < max_order``, is continuous at every break (a
    rest-to-rest move with continuous ``xi_d``; ``y_d^(max_order)`` may jump), ``ValueError``
    unless ``y_d`` is finite (:func:`drake_stableinv.trajectories.CheckReferenceSmoothness`)."""
    CheckReferenceSmoothness(ref, max_order)


def _MakeTimeGrid(window, breaks, time_step):
    """``(times (N,), segment_starts)``: nodes on ``window`` that include every break inside it,
    each segment between breaks divided uniformly with steps of at most ``time_step``;
    ``segment_starts`` are the node indices of the breaks, plus ``N - 1``."""
    t_a, t_b = window
    pts = [t_a] + [b for b in np.unique(breaks) if t_a < b < t_b] + [t_b]
    times = [np.array([t_a])]
    seg = [0]
    count = 1
    for lo, hi in zip(pts[:-1], pts[1:], strict=True):
        k = max(1, math.ceil((hi - lo) / time_step - 1e-9))
        seg_times = lo + (hi - lo) * np.arange(1, k + 1) / k
        seg_times[-1] = hi  # lo + (hi - lo) can miss hi by an ulp: a break must be a node
        times.append(seg_times)
        count += k
        seg.append(count - 1)
    return np.concatenate(times), seg


def _StepMaps(A, E, h, p):
    """``Phi = exp(A h)`` and ``Gamma_j = int_0^h exp(A (h - s)) E s^j / j! ds`` for j <= p."""
    n, q = E.shape
    size = n + (p + 1) * q
    M = np.zeros((size, size))
    M[:n, :n] = A
    M[:n, n : n + q] = E
    for j in range(p):
        M[n + j * q : n + (j + 1) * q, n + (j + 1) * q : n + (j + 2) * q] = np.eye(q)
    F = scipy.linalg.expm(M * h)
    return F[:n, :n], F[:n, n:]


def _Recurrence(A, steps, inv, f, z0, max_condition=1e4):
    """``z_0 = z0``, ``z_{i+1} = Phi_{inv[i]} z_i + f_i`` with ``Phi_g = exp(A h_g)``.

    Vectorized in the eigenbasis of ``A`` (one first-order IIR filter per mode and run of equal
    steps, ``scipy.signal.lfilter``) when its eigenvectors are well conditioned; otherwise a
    plain loop over the steps.

    Parameters
    ----------
    A : (n, n) ndarray
    steps : list of (h_g, Phi_g)
    inv : (K-1,) int ndarray
        Group of each step.
    f : (n, K-1) ndarray
    z0 : (n,) ndarray

    Returns
    -------
    (n, K) ndarray
    """
    n, K1 = f.shape
    Z = np.empty((n, K1 + 1))
    Z[:, 0] = z0
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > max_condition:
        zc = np.asarray(z0, dtype=float).copy()
        for i in range(K1):
            zc = steps[inv[i]][1] @ zc + f[:, i]
            Z[:, i + 1] = zc
        return Z
    g = np.linalg.solve(V, f.astype(complex))
    w = np.empty((n, K1 + 1), dtype=complex)
    w[:, 0] = np.linalg.solve(V, np.asarray(z0, dtype=complex))
    bounds = np.concatenate([[0], np.nonzero(np.diff(inv))[0] + 1, [K1]])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        h = steps[inv[a]][0]
        mu = np.exp(lam * h)
        for j in range(n):
            w[j, a + 1 : b + 1] = scipy.signal.lfilter(
                [1.0], [1.0, -mu[j]], g[j, a:b], zi=[mu[j] * w[j, a]]
            )[0]
    Z[:, 1:] = np.real(V @ w[:, 1:])
    return Z


def _Taylor(wd, h_steps):
    """Left limit at the step end of the Taylor data ``wd (p+1, q, K)`` after steps ``h (K,)``."""
    p1 = wd.shape[0]
    out = np.zeros_like(wd)
    for j in range(p1):
        for i in range(j, p1):
            out[j] += wd[i] * (h_steps ** (i - j) / math.factorial(i - j))[None, :]
    return out


def _WData(ref, times, r, p, y_offset):
    """``w^(j)`` at nodes, ``(p+1, rho+m, K)``, with ``w = [xi; y^(r)]`` and ``xi`` ordered as
    (2.14); the output offset ``y_offset`` is removed from ``y``."""
    rmax = max(r)
    D = ref.Derivatives(times, rmax + p)
    D[0] -= y_offset[:, None]
    m = len(r)
    rows_xi = []
    rows_v = []
    for i in range(m):
        for k in range(r[i]):
            rows_xi.append((i, k))
        rows_v.append((i, r[i]))
    order = rows_xi + rows_v
    W = np.empty((p + 1, len(order), times.size))
    for row, (i, k) in enumerate(order):
        W[:, row, :] = D[k : k + p + 1, i, :]
    return W


def ComputeLinearStableInverse(
    report: ZeroDynamicsReport,
    ref,
    *,
    window=None,
    tolerance: float = 1e-8,
    time_step=None,
    taylor_degree=None,
    extend_window: bool = True,
) -> StableInverseResult:
    """Exact stable inverse of the linearization in ``report`` for the reference ``ref``.

    Parameters
    ----------
    report : ZeroDynamicsReport
        From :func:`AnalyzeZeroDynamics` at the start equilibrium.
    ref : Reference
        Rest-to-rest reference starting at the output of the start equilibrium.
    window : (t_a, t_b), optional
        Default: ``[t0 - T_pre, tf + T_post]`` from ``report.preview_time(tolerance)``,
        lengthened if the inverse has not decayed to ``tolerance`` at its ends.
    tolerance : float
        Relative decay required at both window ends.
    time_step : float, optional
        Largest step [s] of the sample grid (the discretization is exact; the step sets the
        accuracy of the cubic-Hermite trajectories between samples).
    taylor_degree : int, optional
        Degree ``p`` of the per-step polynomial of ``w`` (default: the reference's polynomial
        degree, else 5).
    extend_window : bool
        With the default window, lengthen it when needed instead of raising.

    Returns
    -------
    StableInverseResult

    Raises
    ------
    NotHyperbolicError, PreviewWindowError, ValueError
    """
    start = _time.perf_counter()
    lin = report.linearization
    nf = report.normal_form
    if not report.is_hyperbolic:
        bad = report.imaginary_axis_eigenvalues
        raise _NotHyperbolic(
            "", bad, " (thesis Assumption 3). Add damping or choose another output")
    if np.linalg.norm(lin.f0) > 1e-8 * max(1.0, np.linalg.norm(lin.A @ lin.x0) + 1.0):
        raise ValueError(
            f"context is not an equilibrium: |xdot| = {np.linalg.norm(lin.f0):.3g}. The move must "
            "start at rest; set the context's state and input to an equilibrium"
        )
    r = nf.relative_degree
    m = len(r)
    if ref.num_outputs != m:
        raise ValueError(f"y_d has {ref.num_outputs} outputs but the system output has {m}")
    _CheckRestToRest(ref, max(r))
    scale_y = max(1.0, float(np.max(np.abs(ref.y0))))
    if np.max(np.abs(ref.y0 - lin.y0)) > 1e-9 * scale_y:
        raise ValueError(
            f"y_d starts at {ref.y0.tolist()} but the output at the start equilibrium (context) is "
            f"{lin.y0.tolist()}; start the move where the system rests"
        )
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")

    V, Vinv, A_s, A_u = report.split()
    ns = A_s.shape[0]
    Ez = Vinv @ nf.E
    E_s, E_u = Ez[:ns], Ez[ns:]
    k = nf.A_zd.shape[0]

    T_pre, T_post = report.preview_time(tolerance)
    user_window = window is not None
    if user_window:
        t_a, t_b = (float(window[0]), float(window[1]))
        if not (np.isfinite(t_a) and np.isfinite(t_b)) or t_a > ref.t0 or t_b < ref.tf:
            raise ValueError(
                f"window {window} must contain the move [t0, tf] = [{ref.t0}, {ref.tf}]"
            )
    else:
        t_a, t_b = ref.t0 - T_pre, ref.tf + T_post

    speeds = [2.0 * np.pi / (ref.tf - ref.t0)]
    if k:
        speeds.append(float(np.max(np.abs(report.eigenvalues))))
    step_given = time_step is not None
    if time_step is None:
        time_step = min(0.02 / max(speeds), (ref.tf - ref.t0) / 200.0)
    if not (np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"time_step must be positive, got {time_step}")
    if not user_window:
        # u_d jumps at an end of the move without preview there: one step at rest beyond it, so
        # that the value held outside the window is the equilibrium input, not the limit inside
        jump_0, jump_f = _EndJumps(ref, r)
        t_a = ref.t0 - time_step if T_pre == 0 and jump_0 else t_a
        t_b = ref.tf + time_step if T_post == 0 and jump_f else t_b
    p = taylor_degree
    if p is None:
        p = ref.polynomial_degree if ref.polynomial_degree is not None else 5
    p = int(p)

    # Equilibria at rest before and after the move: w = [xi_const; 0].
    w_start = _WData(ref, np.array([ref.t0 - 1.0]), r, 0, lin.y0)[0, :, 0]
    w_end = _WData(ref, np.array([ref.tf + 1.0]), r, 0, lin.y0)[0, :, 0]
    zs_start = -np.linalg.solve(A_s, E_s @ w_start) if ns else np.zeros(0)
    zu_end = -np.linalg.solve(A_u, E_u @ w_end) if k - ns else np.zeros(0)
    zs_end = -np.linalg.solve(A_s, E_s @ w_end) if ns else np.zeros(0)
    zu_start = -np.linalg.solve(A_u, E_u @ w_start) if k - ns else np.zeros(0)

    def solve_on(t_a, t_b):
        CheckSampleBudget((t_a, t_b), ref.breaks(), time_step, _BytesPerSample(lin, p, r),
                          step_given=step_given, window_given=user_window, move=(ref.t0, ref.tf))
        times, seg = _MakeTimeGrid((t_a, t_b), ref.breaks(), time_step)
        K = times.size
        W = _WData(ref, times, r, p, lin.y0)  # (p+1, q, K)
        hs = np.diff(times)
        # Group the steps by grid segment (all steps of a segment have the same length); segments
        # with the same step share one group, so few matrix exponentials are needed.
        inv = np.empty(K - 1, dtype=int)
        uniq = []
        for a, b in zip(seg[:-1], seg[1:], strict=True):
            h = (times[b] - times[a]) / (b - a)
            same = [i for i, hg in enumerate(uniq) if abs(h - hg) <= 1e-12 * hg]
            g = same[0] if same else len(uniq)
            if not same:
                uniq.append(h)
            inv[a:b] = g
            hs[a:b] = uniq[g]
        z = np.zeros((k, K))
        if ns:
            fs = np.zeros((ns, K - 1))
            steps = []
            for g, _ in enumerate(uniq):
                idx = np.nonzero(inv == g)[0]
                Phi, Gam = _StepMaps(A_s, E_s, hs[idx[0]], p)
                steps.append((hs[idx[0]], Phi))
                Wg = W[:, :, idx].transpose(2, 0, 1).reshape(idx.size, -1)
                fs[:, idx] = Gam @ Wg.T
            z[:ns, :] = _Recurrence(A_s, steps, inv, fs, zs_start)
        if k - ns:
            fu = np.zeros((k - ns, K - 1))
            steps = []
            for g, _ in enumerate(uniq):
                idx = np.nonzero(inv == g)[0]
                Phi, Gam = _StepMaps(A_u, E_u, hs[idx[0]], p)
                Ginv = np.linalg.inv(Phi)
                steps.append((hs[idx[0]], Ginv))
                Wg = W[:, :, idx].transpose(2, 0, 1).reshape(idx.size, -1)
                fu[:, idx] = -(Ginv @ (Gam @ Wg.T))
            # backward in time: z_i = Ginv z_{i+1} - Ginv f_i, a forward recursion in reversed order
            z[ns:, ::-1] = _Recurrence(-A_u, steps, inv[::-1], fu[:, ::-1], zu_end)
        return times, seg, W, hs, z

    def assemble(times, W, z):
        rho = nf.Xi.shape[0]
        xi = W[0, :rho, :]
        v = W[0, rho:, :]
        dx = nf.P @ xi + nf.N @ (V @ z)
        du = nf.Input(dx, v)
        return dx, du

    def decay(times, W, z):
        dx, du = assemble(times, W, z)
        rho = nf.Xi.shape[0]
        dx_end = nf.P @ w_end[:rho] + nf.N @ (V @ np.concatenate([zs_end, zu_end]))
        du_end = nf.Input(dx_end[:, None], w_end[rho:, None])[:, 0]
        sx = max(np.max(np.abs(dx)), 1e-300)
        su = max(np.max(np.abs(du - du[:, :1])), np.max(np.abs(du - du[:, -1:])), 1e-300)
        dev_a = max(np.max(np.abs(dx[:, 0])) / sx, np.max(np.abs(du[:, 0])) / su)
        dev_b = max(
            np.max(np.abs(dx[:, -1] - dx_end)) / sx, np.max(np.abs(du[:, -1] - du_end)) / su
        )
        return dev_a, dev_b, dx, du

    def needed_window(times, z, dev_a, dev_b):
        # exact tails: z_u decays as exp(A_u (t - t0)) before t0, z_s as exp(A_s (t - tf)) after
        i0 = int(np.searchsorted(times, ref.t0))
        i1 = int(np.searchsorted(times, ref.tf))
        new_a, new_b = t_a, t_b
        if dev_a > tolerance and k - ns:
            dz = z[ns:, i0] - zu_start
            T_now = max(ref.t0 - times[0], 1e-3)
            tgt = np.linalg.norm(scipy.linalg.expm(-A_u * T_now) @ dz) * tolerance / dev_a * 0.5
            T = T_now * 1.05
            while np.linalg.norm(scipy.linalg.expm(-A_u * T) @ dz) > tgt and T < 1e6:
                T *= 1.05
            new_a = ref.t0 - T
        if dev_b > tolerance and ns:
            dz = z[:ns, i1] - zs_end
            T_now = max(times[-1] - ref.tf, 1e-3)
            tgt = np.linalg.norm(scipy.linalg.expm(A_s * T_now) @ dz) * tolerance / dev_b * 0.5
            T = T_now * 1.05
            while np.linalg.norm(scipy.linalg.expm(A_s * T) @ dz) > tgt and T < 1e6:
                T *= 1.05
            new_b = ref.tf + T
        return min(new_a, t_a), max(new_b, t_b)

    for _attempt in range(8):
        times, seg, W, hs, z = solve_on(t_a, t_b)
        dev_a, dev_b, dx, du = decay(times, W, z)
        if dev_a <= tolerance and dev_b <= tolerance:
            break
        new_a, new_b = needed_window(times, z, dev_a, dev_b)
        if user_window or not extend_window:
            raise PreviewWindowError(
                f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
                f"ends: relative deviation {dev_a:.3g} at t_a = {t_a:g} s and {dev_b:.3g} at "
                f"t_b = {t_b:g} s. A window of at least [{new_a:.6g}, {new_b:.6g}] s is needed "
                f"(pre-actuation {ref.t0 - new_a:.4g} s, post-actuation {new_b - ref.tf:.4g} s)",
                (new_a, new_b),
            )
        t_a, t_b = new_a, new_b
    else:  # pragma: no cover - the tails are exact; this only guards against a pathology
        raise PreviewWindowError("could not find a window long enough", (t_a, t_b))

    # Derivatives at the nodes for cubic-Hermite interpolation: right limits from the Taylor data,
    # left limits from the previous step's Taylor polynomial (they differ at the breaks).
    x = lin.x0[:, None] + dx
    u = lin.u0[:, None] + du
    rho = nf.Xi.shape[0]
    A, B = lin.A, lin.B
    xdot_r = A @ dx + B @ du
    udot_r = np.linalg.solve(nf.beta, W[1, rho:, :] - nf.L @ xdot_r) if p >= 1 else 0 * du
    W_left = np.concatenate([W[:, :, :1], _Taylor(W[:, :, :-1], hs)], axis=2)
    # At the end node of each smooth segment the left limits: x is continuous there, but
    # y_d^(r) (so u and xdot) may jump at a break; the left segment ends on its own limit.
    ends = np.asarray(seg[1:], dtype=int)
    t_left = times[ends] - np.array([_LeftEpsilon(ref, t) for t in times[ends]])
    W_end = _WData(ref, t_left, r, p, lin.y0)
    v_scale = 1.0 + np.abs(W[0, rho:]).max()
    jumps = np.abs(W_end[0, rho:] - W[0, rho:, ends].T).max(axis=0) > 1e-9 * v_scale
    ends = ends[jumps]  # where y_d^(r) jumps (elsewhere both limits are the node's values)
    W_left[:, :, ends] = W_end[:, :, jumps]
    u_l = u.copy()
    u_l[:, ends] = lin.u0[:, None] + nf.Input(dx[:, ends], W_left[0, rho:][:, ends])
    xdot_l = xdot_r.copy()
    xdot_l[:, ends] = A @ dx[:, ends] + B @ (u_l[:, ends] - lin.u0[:, None])
    udot_l = np.linalg.solve(nf.beta, W_left[1, rho:, :] - nf.L @ xdot_l) if p >= 1 else 0 * du
    segs_x, segs_u = [], []
    for a, b in zip(seg[:-1], seg[1:], strict=True):
        sl = slice(a, b + 1)
        segs_x.append((times[sl], x[:, sl], xdot_l[:, sl], xdot_r[:, sl]))
        u_seg = u[:, sl].copy()
        u_seg[:, -1] = u_l[:, b]
        segs_u.append((times[sl], u_seg, udot_l[:, sl], udot_r[:, sl]))
    x_d = _HermiteFromSamples(segs_x)
    u_d = _HermiteFromSamples(segs_u)

    # Residual of the output equation on the nodes (exact up to round-off).
    y_res = lin.C @ dx - W[0, : rho, :][_OutputRows(r), :]
    residual = float(np.max(np.abs(y_res))) if y_res.size else 0.0
    return VerifyLinearInverse(StableInverseResult(
        u_d=u_d,
        x_d=x_d,
        window=(float(times[0]), float(times[-1])),
        method="linear",
        iterations=1,
        history=[],
        residual=residual,
        times=times,
        x_samples=x,
        u_samples=u,
        reference=ref,
        zero_dynamics=report,
        runtime_s=_time.perf_counter() - start,
        info={
            "time_step": float(time_step),
            "taylor_degree": p,
            "preview_time": (T_pre, T_post),
            "preview_zeros": _PreviewZerosOf(report.eigenvalues, report.eigenvalues),
            "tolerance_table": _UniformTable(ref, report.slowest_unstable_rate,
                                             report.slowest_stable_rate, time_step),
            "decay": (float(dev_a), float(dev_b)),
        },
    ), lin, tolerance)


def _BytesPerSample(lin, p, r):
    """Estimated memory per sample [bytes]: the result's cubic-Hermite ``PiecewisePolynomial``s
    (about 550 bytes per component, measured) and the Taylor data of ``w``."""
    n, m = lin.B.shape
    return 550.0 * (n + m) + 24.0 * (p + 1) * (sum(r) + m)


def _OutputRows(r):
    """Rows of ``xi`` that hold ``y_i`` themselves."""
    rows = []
    acc = 0
    for ri in r:
        rows.append(acc)
        acc += ri
    return rows
