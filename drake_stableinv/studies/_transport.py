"""Compact, exactly rebuilt copies of a study's prepared data (the nominal inverse and trajectories)
for shipping to process-pool and Dask workers; the serial backend uses the same rebuilt data, so
every backend simulates with bit-identical trajectories."""

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion.result import StableInverseResult


def Lightweight(result):
    """The inverse without its sample arrays and extras (the closed loop needs ``u_d``, ``x_d``)."""
    empty = np.zeros((0, 0))
    return dataclasses.replace(result, times=np.zeros(0), x_samples=empty, u_samples=empty,
                               info={}, history=list(result.history))


@dataclass(frozen=True)
class _PackedTrajectory:
    """A piecewise-cubic ``PiecewisePolynomial`` as its breaks and segment-start Taylor data."""

    # pickling the PiecewisePolynomial itself costs seconds and tens of MB for the ~1e4 segments
    # of an inverse
    breaks: np.ndarray
    taylor: np.ndarray  # (4, rows, segments): value and derivatives 1..3 at the segment starts


def _PackTrajectory(pp):
    """``pp`` as a :class:`_PackedTrajectory` if it is a piecewise-cubic column, else ``pp``."""
    n = pp.get_number_of_segments()
    if pp.cols() != 1 or any(pp.getSegmentPolynomialDegree(i) > 3 for i in range(n)):
        return pp  # not piecewise cubic: pickled as is
    breaks = np.asarray(pp.get_segment_times(), dtype=float)
    starts = breaks[:-1]
    taylor = np.stack([pp.vector_values(starts)] + [pp.derivative(k).vector_values(starts)
                                                    for k in (1, 2, 3)])
    return _PackedTrajectory(breaks, taylor)


def _UnpackTrajectory(packed):
    """The cubic segments of a :class:`_PackedTrajectory`, rebuilt exactly."""
    # cubic Hermite on runs of segments that join with a continuous value and derivative,
    # concatenated where they do not
    if not isinstance(packed, _PackedTrajectory):
        return packed
    b, (v, d, s2, s3) = packed.breaks, packed.taylor
    h = np.diff(b)
    v_end = v + d * h + s2 * h**2 / 2.0 + s3 * h**3 / 6.0
    d_end = d + s2 * h + s3 * h**2 / 2.0
    scale_v = max(float(np.abs(v).max()), 1e-300)
    scale_d = max(float(np.abs(d).max()), 1e-300)
    jump = ((np.abs(v_end[:, :-1] - v[:, 1:]).max(axis=0) > 1e-12 * scale_v)
            | (np.abs(d_end[:, :-1] - d[:, 1:]).max(axis=0) > 1e-9 * scale_d))
    cuts = [0, *list(np.nonzero(jump)[0] + 1), h.size]
    pieces = []
    for a, e in zip(cuts[:-1], cuts[1:], strict=True):
        values = np.column_stack([v[:, a:e], v_end[:, e - 1]])
        derivs = np.column_stack([d[:, a:e], d_end[:, e - 1]])
        pieces.append(PiecewisePolynomial.CubicHermite(b[a:e + 1], values, derivs))
    for piece in pieces[1:]:
        pieces[0].ConcatenateInTime(piece)
    return pieces[0]


def Pack(prepared):
    """``prepared`` with its trajectories packed, recursively through dicts."""
    # PiecewisePolynomials, and the u_d, x_d of StableInverseResults
    if isinstance(prepared, dict):
        return {k: Pack(v) for k, v in prepared.items()}
    if isinstance(prepared, PiecewisePolynomial):
        return _PackTrajectory(prepared)
    if isinstance(prepared, StableInverseResult):
        light = Lightweight(prepared)
        return ("StableInverseResult", light.reference, light.zero_dynamics, {
            f.name: (_PackTrajectory(getattr(light, f.name)) if f.name in ("u_d", "x_d")
                     else getattr(light, f.name))
            for f in dataclasses.fields(light) if f.name not in ("reference", "zero_dynamics")})
    return prepared


def Unpack(packed):
    """Inverse of :func:`Pack`."""
    if isinstance(packed, dict):
        return {k: Unpack(v) for k, v in packed.items()}
    if isinstance(packed, _PackedTrajectory):
        return _UnpackTrajectory(packed)
    if isinstance(packed, tuple) and len(packed) == 4 and packed[0] == "StableInverseResult":
        _, reference, zero_dynamics, fields = packed
        values = {k: _UnpackTrajectory(v) for k, v in fields.items()}
        return StableInverseResult(reference=reference, zero_dynamics=zero_dynamics, **values)
    return packed
