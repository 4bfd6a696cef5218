"""What the chapter experiments share: the reference option, the simulated span, report pieces."""

import numpy as np

from drake_stableinv.trajectories import ReferenceFromSpec


def ResolveReference(given, default):
    """``(reference, spec)`` of a chapter's ``reference`` option: None (``default``, profile
    ``"thesis"``), a ``--reference`` object (missing keys from ``default``) or a Reference."""
    if given is None:
        return default, {**default.to_dict(), "profile": "thesis"}
    if isinstance(given, dict):
        reference = ReferenceFromSpec(given, default=default, thesis=default)
        return reference, {**reference.to_dict(), "profile": given.get("profile", "thesis")}
    return given, given.to_dict()


#: The simulated span is at most this long [s], or this many durations of the move: before the
#: move the plant only rests (the feedforward is constant there), so a longer span costs minutes
#: and changes nothing.
MAX_SPAN_S, MAX_SPAN_MOVES = 60.0, 20.0


def SimulatedSpan(reference, start_time, tail, num_outputs, robot):
    """``(start_time, end_time)`` of the closed-loop runs, ``end_time = tf + tail``, checked (at
    most ``max(MAX_SPAN_S, MAX_SPAN_MOVES (tf - t0))`` long)."""
    if reference.num_outputs != num_outputs:
        count = {1: "one output", 2: "two outputs"}.get(num_outputs, f"{num_outputs} outputs")
        raise ValueError(f"the {robot} has {count}; the reference has {reference.num_outputs}")
    start_time = float(start_time)
    end_time = float(reference.tf + tail)
    if not np.isfinite(start_time) or not start_time < end_time:
        raise ValueError(f"start_time (--start-time) must be finite and before the end of the "
                         f"simulation ({end_time:g} s = tf + {tail:g} s), got {start_time}")
    longest = max(MAX_SPAN_S, MAX_SPAN_MOVES * float(reference.tf - reference.t0))
    if end_time - start_time > longest:
        raise ValueError(
            f"start_time (--start-time) {start_time:g} s: the simulation [{start_time:g}, "
            f"{end_time:g}] s would last {end_time - start_time:.4g} s for a move of "
            f"{reference.tf - reference.t0:.4g} s; before the move the plant only rests, so start "
            f"at {end_time - longest:.4g} s or later (a simulated span is at most "
            f"max({MAX_SPAN_S:g} s, {MAX_SPAN_MOVES:g} (tf - t0)))")
    return start_time, end_time


def CheckStable(eigenvalues, what):
    """ValueError naming the unstable eigenvalues of a closed loop ``with {what}``."""
    ev = np.asarray(eigenvalues, dtype=complex)
    if np.max(ev.real) >= 0.0:
        bad = ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" for v in ev[ev.real >= 0.0])
        raise ValueError(f"the closed loop with {what} is not stable: eigenvalues {bad}")


def Pairs(ev):
    """Eigenvalues as the report's ``[[re, im], ...]``."""
    return [[float(v.real), float(v.imag)] for v in np.asarray(ev, dtype=complex)]


def FineSamples(window):
    """Grid size for pre- / post-actuation to ~1e-4 s."""
    return int(min(400001, max(20001, (window[1] - window[0]) / 1e-4 + 1)))


def InverseReport(inverse):
    """The report's ``inverse`` object with pre- and post-actuation refined to ~1e-4 s and the
    zeros that set them (``preview_zeros``: ``[re, im]`` of the slowest unstable zero at the start
    and of the slowest stable one at the end)."""
    inv = inverse.ReportDict()
    fine = inverse.Metrics(num_samples=FineSamples(inverse.window))
    inv["preactuation_s"] = fine.preactuation_s
    inv["postactuation_s"] = fine.postactuation_s
    inv["requested_method"] = inverse.info.get("requested_method")
    inv["preview_zeros"] = inverse.info.get("preview_zeros")
    return inv
