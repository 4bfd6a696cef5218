"""Argument checks and resource bounds, applied before anything large is allocated.

- The arguments of the core API that are easy to get wrong in type (ports, window, tolerance,
  time step, a context of another system, a non-finite linearization): a ``ValueError`` that
  names the argument, never a ``TypeError`` from deep inside numpy or a Drake ``RuntimeError``.
- The memory an inverse needs, estimated from its window, time step and sizes before the sample
  grid is made: more than :func:`MemoryBudget` is a ``ValueError`` that names the argument that
  asked for it, the sample count and what would fit.  The budget is the smaller of half the
  memory available and ``STABLEINV_MAX_MEMORY`` (bytes, or with a ``K``/``M``/``G``/``T``
  suffix; default :data:`DEFAULT_MAX_MEMORY`).
- The same for a simulation's logs (:func:`CheckLogBudget`).

Large inverses are announced on the ``drake_stableinv`` logger (the command line prints them).
"""

import logging
import math
import numbers
import os

import numpy as np

__all__ = []

#: Default upper bound of the memory [bytes] one inverse or one simulation log may take.
DEFAULT_MAX_MEMORY = 8 * 2**30
#: Inverses of more samples than this are announced on the logger (they take seconds).
_ANNOUNCE_SAMPLES = 100_000

_LOG = logging.getLogger("drake_stableinv")
_SUFFIX = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


# --------------------------------------------------------------------------------------------
# arguments
# --------------------------------------------------------------------------------------------


def _IsReal(value):
    """A real number (not a bool, not a string)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def CheckPortIndex(index, name):
    """``index`` (an integer or a Drake ``InputPortIndex`` / ``OutputPortIndex``) as an ``int``;
    ``ValueError`` naming ``name`` for anything else (a float such as 0.5, a bool)."""
    if isinstance(index, numbers.Integral) and not isinstance(index, bool | np.bool_):
        return int(index)
    if type(index).__name__ in ("InputPortIndex", "OutputPortIndex"):
        return int(index)
    raise ValueError(f"{name} must be a port index (int) or a port name (str), got "
                     f"{type(index).__name__} {index!r}")


def CheckContext(system, context):
    """``ValueError`` unless ``context`` (not None) was made by ``system``."""
    if context is None:
        return
    try:
        system.ValidateContext(context)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(
            f"context was not created by this system ({first}); use system.CreateDefaultContext()"
            ", or GetMyContextFromRoot for a subsystem of a Diagram") from None


def CheckArguments(window, tolerance, time_step):
    """The numeric arguments of ``ComputeStableInverse``: ``ValueError`` naming the argument.

    Parameters
    ----------
    window : (t_a, t_b) or None
        Two finite numbers [s], ``t_a < t_b``.
    tolerance : float
        A number in ``(0, 1)``.
    time_step : float or None
        A positive finite number [s].
    """
    if not _IsReal(tolerance) or not 0.0 < float(tolerance) < 1.0:
        raise ValueError(f"tolerance must be a number in (0, 1), got {tolerance!r}")
    if time_step is not None and not (_IsReal(time_step) and math.isfinite(time_step)
                                      and time_step > 0):
        raise ValueError(f"time_step must be positive (a number of seconds, or None for the "
                         f"default), got {time_step!r}")
    if window is None:
        return
    try:
        pair = list(window)
    except TypeError:
        raise ValueError(f"window must be a pair (t_a, t_b) of times [s], got {window!r}") from None
    if len(pair) != 2 or not all(_IsReal(v) and math.isfinite(v) for v in pair):
        raise ValueError(f"window must be a pair (t_a, t_b) of finite times [s], got {window!r}")
    if not pair[0] < pair[1]:
        raise ValueError(f"window must have t_a < t_b, got {window!r}")


def CheckLinearization(lin):
    """``ValueError`` naming the non-finite Jacobian of a linearization (e.g. NaN in ``A``)."""
    for name in ("A", "B", "C", "D"):
        M = np.asarray(getattr(lin, name), dtype=float)
        if not np.all(np.isfinite(M)):
            what = "NaN" if np.any(np.isnan(M)) else "infinite values"
            raise ValueError(
                f"system: its linearization at the context has {what} in {name}; the system's "
                "matrices, parameters or equations are not finite there")


#: Largest ``time_step * |lambda|`` of a zero-dynamics eigenvalue the collocation accepts: beyond it
#: a Hermite-Simpson step damps the mode by less than 12 % (its amplification (1 + z/2 + z^2/12)
#: / (1 - z/2 + z^2/12) tends to 1), so the inverse cannot decay at the window ends.
MAX_STEP_TIMES_RATE = 100.0


def CheckStepResolution(time_step, eigenvalues):
    """``ValueError`` naming ``time_step`` when it is too coarse for the fastest zero-dynamics
    eigenvalue (``time_step * |lambda| > MAX_STEP_TIMES_RATE``; nonlinear methods).

    Parameters
    ----------
    time_step : float
        The user's sample step [s].
    eigenvalues : array_like of complex
        Zero-dynamics eigenvalues at the start and end equilibria [1/s].
    """
    ev = np.asarray(eigenvalues, dtype=complex).ravel()
    if not ev.size:
        return
    fastest = float(np.max(np.abs(ev)))
    if time_step * fastest > MAX_STEP_TIMES_RATE:
        raise ValueError(
            f"time_step={time_step:.3g} s does not resolve the zero dynamics: its fastest "
            f"eigenvalue has |lambda| = {fastest:.4g} 1/s, time_step |lambda| = "
            f"{time_step * fastest:.3g} > {MAX_STEP_TIMES_RATE:g}, where a collocation step no "
            "longer damps that mode (the inverse could not decay at the window ends); use "
            f"time_step <= {MAX_STEP_TIMES_RATE / fastest:.3g} s (the default is "
            f"{0.1 / fastest:.3g} s), or a model without so fast a mode")


# --------------------------------------------------------------------------------------------
# memory
# --------------------------------------------------------------------------------------------


def _ParseBytes(text):
    """``"8G"``, ``"512M"``, ``"1e9"`` -> bytes (None if not a size)."""
    text = text.strip().upper().removesuffix("B").removesuffix("I")
    suffix = text[-1:] if text[-1:] in _SUFFIX else ""
    try:
        value = float(text[: len(text) - len(suffix)]) * _SUFFIX[suffix]
    except ValueError:
        return None
    return value if value > 0 else None


def _MemAvailable(meminfo):
    """Bytes of the ``MemAvailable:`` line (in kB) of the contents ``meminfo`` (bytes) of
    ``/proc/meminfo``, or None without one."""
    for line in meminfo.split(b"\n"):
        if line.startswith(b"MemAvailable:"):
            return float(line.split()[1]) * 1024
    return None


def _AvailableMemory():
    """Bytes of memory available to the process (``MemAvailable``), or None if unknown."""
    try:  # read whole by the OS calls (no text file object: half the cost of a call)
        fd = os.open("/proc/meminfo", os.O_RDONLY)
        try:
            chunks = []
            while chunk := os.read(fd, 8192):
                chunks.append(chunk)
        finally:
            os.close(fd)
        available = _MemAvailable(b"".join(chunks))
        if available is not None:
            return available
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def MemoryBudget():
    """``(bytes, description)``: the most memory one inverse or one log may take."""
    limit, source = float(DEFAULT_MAX_MEMORY), "the default limit"
    env = os.environ.get("STABLEINV_MAX_MEMORY")
    if env:
        parsed = _ParseBytes(env)
        if parsed is None:
            raise ValueError(f"STABLEINV_MAX_MEMORY must be a size such as 8G or 512M, got {env!r}")
        limit, source = parsed, "STABLEINV_MAX_MEMORY"
    available = _AvailableMemory()
    if available is not None and 0.5 * available < limit:
        return 0.5 * available, "half the memory available"
    return limit, source


def _Gib(nbytes):
    return f"{nbytes / 2**30:.3g} GiB"


def CountSamples(window, breaks, time_step):
    """Samples of a grid on ``window`` with every break inside it a node and steps of at most
    ``time_step`` (as the methods make it), as a float (it may be astronomically large)."""
    t_a, t_b = float(window[0]), float(window[1])
    # the distinct breaks inside (a set of floats: np.unique's values, at a tenth of its cost)
    inside = {b for b in np.asarray(breaks, dtype=float).ravel().tolist() if t_a < b < t_b}
    pts = [t_a] + sorted(inside) + [t_b]
    total = 1.0
    for lo, hi in zip(pts[:-1], pts[1:], strict=True):
        total += max(1.0, math.ceil((hi - lo) / time_step - 1e-9))
    return total


def CheckSampleBudget(window, breaks, time_step, bytes_per_sample, *, step_given, window_given,
                      move=None):
    """``ValueError`` when the inverse on ``window`` with ``time_step`` needs more memory than
    :func:`MemoryBudget`; returns the sample count.

    Parameters
    ----------
    window : (t_a, t_b)
        The window the grid covers [s].
    breaks : array_like
        Break times of the reference [s] (nodes of the grid).
    time_step : float
        Largest step [s].
    bytes_per_sample : float
        The method's memory per sample (estimated).
    step_given, window_given : bool
        Whether the user gave ``time_step`` / ``window`` (the message names what to change).
    move : (t0, tf), optional
        The move, for the message when both are defaults.
    """
    count = CountSamples(window, breaks, time_step)
    need = count * bytes_per_sample
    budget, source = MemoryBudget()
    if need <= budget:
        if count > _ANNOUNCE_SAMPLES:
            _LOG.info("stable inverse: %s samples on [%.6g, %.6g] s (time step %.3g s, about %s)",
                      f"{int(count):,}", window[0], window[1], time_step, _Gib(need))
        return int(count)
    fit = max(int(budget // bytes_per_sample), 2)
    t_a, t_b = float(window[0]), float(window[1])
    min_step = (t_b - t_a) / max(fit - 1, 1)
    if step_given:
        what = f"time_step={time_step:.3g} s"
    elif window_given:
        what = f"window=({t_a:g}, {t_b:g})"
    else:
        t0, tf = move if move is not None else (t_a, t_b)
        what = (f"y_d (a move of {tf - t0:.3g} s on [{t0:g}, {tf:g}] s; the default time_step "
                f"{time_step:.3g} s follows from it and from the zero dynamics)")
    raise ValueError(
        f"{what}: the inverse on the window [{t_a:.6g}, {t_b:.6g}] s needs "
        f"{_Count(count)} samples (about {_Gib(need)}), more than fit in {_Gib(budget)} "
        f"({source}): at most {fit:,} samples, i.e. a time_step of at least {min_step:.3g} s on "
        "this window. Use a larger time_step, a shorter window or move, or raise "
        "STABLEINV_MAX_MEMORY")


def _Count(count):
    """A sample count for a message (``1.2e+12`` when too large to print in full)."""
    return f"{int(count):,}" if count < 1e15 else f"{count:.3g}"


def CheckLogBudget(start_time, end_time, period, width, what="the simulation"):
    """``ValueError`` when logging ``width`` values every ``period`` over ``[start_time,
    end_time]`` needs more memory than :func:`MemoryBudget` (names ``start_time``/``end_time``).

    Parameters
    ----------
    start_time, end_time : float
        The simulated span [s].
    period : float
        The loggers' period [s].
    width : int
        Values logged per sample (all loggers).
    what : str
        What is simulated, for the message.
    """
    if not (period and period > 0 and width > 0):
        return
    count = (end_time - start_time) / period + 1
    need = count * (width + 1) * 8.0 * 3  # Drake's log, its copy, the merged arrays
    budget, source = MemoryBudget()
    if need > budget:
        fit = budget / ((width + 1) * 8.0 * 3)
        raise ValueError(
            f"start_time={start_time:g} s, end_time={end_time:g} s: logging {what} every "
            f"{period:g} s needs {_Count(count)} samples (about {_Gib(need)}), more than fit in "
            f"{_Gib(budget)} ({source}); at most {fit * period:.3g} s can be simulated")
