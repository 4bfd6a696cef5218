"""Property test of the command line (hypothesis): whatever the references, gains, ``--set``
values and start times, ``drake-stableinv run flexible-joint`` either exits 0 with a report of
finite numbers or exits 2 with one line on stderr, never a traceback (and never 1, the exit of an
unexpected exception).

The default variant keeps the runs cheap: moderate moves (most of them valid), a few examples, and
the chapter's comparator, causal inverse and second simulation switched off with a coarser
integrator accuracy (the property is about the plumbing and the checks, not the numbers); the slow
variant draws extreme values too and runs many more examples.
"""

import contextlib
import dataclasses
import io
import json
import math
import os
import tempfile

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drake_stableinv import cli
from drake_stableinv.chapters import ch5
from drake_stableinv.robots.flexible_joint import FlexibleJointParams

NAMES = [f.name for f in dataclasses.fields(FlexibleJointParams)]
DEFAULTS = dataclasses.asdict(FlexibleJointParams())

_JUNK = st.one_of(st.none(), st.booleans(), st.text(max_size=4),
                  st.lists(st.integers(-3, 3), max_size=2),
                  st.dictionaries(st.text(max_size=2), st.integers(), max_size=1))
_ANY_NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**9, 10**9))


def _Values(moderate):
    """A number of a realistic size (moderate) or anything."""
    return st.floats(-3.0, 3.0) if moderate else st.one_of(_ANY_NUMBER, _JUNK)


@st.composite
def _References(draw, moderate):
    spec = {}
    if draw(st.booleans()):
        spec["profile"] = draw(st.one_of(st.sampled_from(["thesis", "cycloidal", "quintic"]),
                                         _JUNK))
    if draw(st.booleans()):
        t0 = draw(st.floats(0.0, 2.0) if moderate else _ANY_NUMBER)
        spec["t0"] = t0
        if draw(st.booleans()):
            length = draw(st.floats(0.2, 2.0) if moderate else _ANY_NUMBER)
            tf = t0 + length if all(isinstance(v, int | float) for v in (t0, length)) else length
            spec["tf"] = tf
    for key in ("y0", "yf"):
        if draw(st.integers(0, 3)) == 0:
            value = draw(_Values(moderate))
            spec[key] = draw(st.sampled_from([value, [value]]))
    if not moderate and draw(st.integers(0, 4)) == 0:
        spec[draw(st.text(min_size=1, max_size=3))] = draw(_JUNK)
    return spec


@st.composite
def _Gains(draw, moderate):
    gains = {}
    if draw(st.booleans()):
        gains["a_p"] = draw(st.floats(1e3, 1e5) if moderate else st.one_of(_ANY_NUMBER, _JUNK))
    if draw(st.booleans()):
        gains["a_d"] = draw(st.floats(10.0, 1e4) if moderate else st.one_of(_ANY_NUMBER, _JUNK))
    if draw(st.integers(0, 3)) == 0:
        gains["io_poles"] = draw(st.one_of(st.lists(st.floats(-50.0, 5.0), max_size=4), _JUNK))
    return gains


@st.composite
def _Settings(draw, moderate):
    items = []
    for _ in range(draw(st.integers(0, 2))):
        name = draw(st.sampled_from(NAMES) if moderate else
                    st.one_of(st.sampled_from(NAMES), st.text(max_size=3)))
        if moderate:
            value = repr(DEFAULTS[name] * draw(st.floats(0.5, 2.0)))
        else:
            value = draw(st.one_of(_ANY_NUMBER.map(repr), st.text(max_size=4)))
        items += ["--set", f"{name}={value}"]
    return items


@st.composite
def _Arguments(draw, moderate):
    argv = ["run", "flexible-joint", "--quiet"]
    if draw(st.integers(0, 2)):
        argv += ["--reference", json.dumps(draw(_References(moderate)))]
    if draw(st.integers(0, 2)) == 0:
        argv += ["--gains", json.dumps(draw(_Gains(moderate)))]
    argv += draw(_Settings(moderate))
    if draw(st.integers(0, 3)) == 0:
        start = draw(st.floats(-1.0, 1.5) if moderate else st.one_of(_ANY_NUMBER, st.text(
            max_size=3)))
        argv += [f"--start-time={start}"]
    return argv


def _Cheap(**overrides):
    """The chapter's options with the comparator, the causal inverse and the run from x_d off and
    a coarse integrator (the same code paths for the inputs, a fraction of the time)."""
    base = _CHEAP_BASE(comparator=False, causal=False, from_desired_state=False, accuracy=1e-3)
    return dataclasses.replace(base, **overrides) if overrides else base


_CHEAP_BASE = ch5.Options


def _Check(argv):
    """Run ``argv``; assert the property; return the exit status."""
    out, err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "report.json")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli.main([*argv, "--json", path])
        text = err.getvalue()
        assert rc in (0, 2), f"exit {rc} for {argv}: {text}"
        event(f"exit {rc}" + (f": {text.split(':')[2].strip()[:40]}" if rc else ""))
        assert "Traceback" not in text, text
        if rc == 0:
            assert text == "", text
            with open(path, encoding="utf-8") as f:
                report = json.loads(f.read(),
                                    parse_constant=lambda c: pytest.fail(f"{c} in the report"))
            numbers = []

            def walk(v):
                if isinstance(v, dict):
                    for w in v.values():
                        walk(w)
                elif isinstance(v, list):
                    for w in v:
                        walk(w)
                elif isinstance(v, int | float) and not isinstance(v, bool):
                    numbers.append(v)

            walk(report)
            assert numbers and all(math.isfinite(v) for v in numbers)
            assert report["robot"] == "flexible-joint" and "inverse" in report
        else:
            lines = text.splitlines()
            assert len(lines) == 1, text
            assert lines[0].startswith("drake-stableinv: error: "), text
            assert not os.path.exists(path)  # nothing written on an error
    return rc


_PROFILE = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@settings(max_examples=12, **_PROFILE)
@given(argv=_Arguments(moderate=True))
def test_cli_exits_0_with_a_finite_report_or_2_with_one_line(argv):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ch5, "Options", _Cheap)
        _Check(argv)


@pytest.mark.slow
@settings(max_examples=150, **_PROFILE)
@given(argv=st.one_of(_Arguments(moderate=True), _Arguments(moderate=False)))
def test_cli_property_extreme_values(argv):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ch5, "Options", _Cheap)
        _Check(argv)
