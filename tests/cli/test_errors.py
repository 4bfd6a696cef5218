"""Issue 16's command lines: each gives one line on stderr and exit 2 (never a traceback, never a
silent exit 0), output paths are checked before anything is computed, a failed write keeps the old
report, resources are bounded before they are allocated, and Ctrl-C / SIGTERM exit 130 / 143 with
one line at any point, also while the libraries load."""

import errno
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from drake_stableinv import cli
from drake_stableinv.chapters import ch5

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _OneLine(capsys, argv, needle, rc=2):
    code = cli.main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == rc, captured.err
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("drake-stableinv: error: ") and needle in lines[0], lines[0]
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.fixture
def no_chapter_run(monkeypatch):
    """The chapter's Run must not be reached (the error comes first)."""
    def fail(options, progress):
        raise AssertionError("the run started although the command line is invalid")

    monkeypatch.setattr(ch5, "Run", fail)


# ---- argparse: one line with a --help hint --------------------------------------------------


@pytest.mark.parametrize(("argv", "needle"), [
    (["run", "flexjoint"], "invalid choice: 'flexjoint'"),
    (["run", "space-robot", "--solver", "cplex"], "invalid choice: 'cplex'"),
    (["run", "flexible-joint", "--start-time", "abc"], "invalid float value: 'abc'"),
    (["run"], "required: ROBOT"),
    (["demo", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_argparse_errors_are_one_line_with_a_help_hint(capsys, argv, needle):
    line = _OneLine(capsys, argv, needle)
    assert line.endswith("--help')")
    assert "usage:" not in capsys.readouterr().err


# ---- output paths, checked before computing --------------------------------------------------


def test_output_paths_are_checked_before_the_run(capsys, tmp_path, no_chapter_run):
    afile = tmp_path / "afile"
    afile.write_text("x")
    run = ["run", "flexible-joint", "--quiet"]
    _OneLine(capsys, [*run, "--json", ""], "--json: empty path")
    _OneLine(capsys, [*run, "--json", "."], "--json: '.' is a folder")
    _OneLine(capsys, [*run, "--json", str(tmp_path)], "is a folder")
    _OneLine(capsys, [*run, "--json", str(afile / "out.json")], "is a file")
    _OneLine(capsys, [*run, "--plot", str(afile / "no" / "fig.png")], "is a file")
    _OneLine(capsys, [*run, "--plot", str(tmp_path / "fig.xyz")], "unknown figure format 'xyz'")
    _OneLine(capsys, [*run, "--plot", ""], "--plot: empty path")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing created


def test_a_missing_output_folder_is_created(tmp_path, monkeypatch):
    monkeypatch.setattr(ch5, "Run", lambda options, progress: "exp")
    monkeypatch.setattr(ch5, "Report", lambda exp: {"robot": "flexible-joint"})
    path = tmp_path / "no" / "dir" / "r.json"
    assert cli.main(["run", "flexible-joint", "--quiet", "--json", str(path)]) == 0
    assert json.loads(path.read_text())["robot"] == "flexible-joint"


def test_a_full_disk_keeps_the_old_report(capsys, tmp_path, monkeypatch):
    """The issue's ENOSPC case through the command line: one line, exit 2, the old report intact
    and no temporary file left."""
    path = tmp_path / "report.json"
    path.write_text('{"good": 1}\n')
    monkeypatch.setattr(ch5, "Run", lambda options, progress: "exp")
    monkeypatch.setattr(ch5, "Report", lambda exp: {"robot": "flexible-joint",
                                                    "big": list(range(5000))})

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    _OneLine(capsys, ["run", "flexible-joint", "--quiet", "--json", str(path)],
             "report.json: No space left on device; the existing file is unchanged")
    assert json.loads(path.read_text()) == {"good": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


# ---- bad --reference values: one line, before anything runs ----------------------------------


@pytest.mark.parametrize(("reference", "needle"), [
    ('{"t0": [1]}', "t0 must be a finite number"),
    ('{"t0": null}', "t0 must be a finite number"),
    ('{"tf": true}', "tf must be a finite number"),
    ('{"t0": NaN}', "t0 must be a finite number"),
    ('{"y0": {"a": 1}}', "y0 must be a finite number or a list"),
    ('{"yf": ["x"]}', "yf must be a finite number or a list"),
    ('{"profile": 3}', "profile must be a string"),
    (".", "'.' is a folder, not a JSON file"),
])
def test_bad_reference_values_are_one_line(capsys, no_chapter_run, reference, needle):
    _OneLine(capsys, ["run", "flexible-joint", "--quiet", "--reference", reference], needle)


def test_space_robot_terms_zero_is_refused(capsys):
    _OneLine(capsys, ["run", "space-robot", "--quiet", "--terms", "0"], "--terms must be >= 1")


# ---- resource bounds: refused before allocating, quickly ---------------------------------------


@pytest.mark.parametrize(("argv", "needle"), [
    (["--reference", '{"t0": 1, "tf": 1e6}'], "samples"),
    (["--set", "k1=1e12"], "samples"),
    (["--start-time=-1000"], "before the move the plant only rests, so start at -57 s or later"),
])
def test_runs_that_would_not_end_are_refused_quickly(capsys, argv, needle):
    tic = time.perf_counter()
    line = _OneLine(capsys, ["run", "flexible-joint", "--quiet", *argv], needle)
    assert time.perf_counter() - tic < 60  # was: 132 s, minutes, 12 GB, minutes
    if needle == "samples":
        assert "fit" in line and "time_step" in line


def test_a_1ms_move_gives_an_accurate_inverse_and_notes_the_failed_comparator(tmp_path, capsys):
    """The issue's 1 ms move ran 132 s and died in a Drake RuntimeError of the comparator's
    simulation.  The uniform grid it needed was refused by the sample budget; the error-controlled
    grid with exact tails computes it in bounded memory (about 8000 samples) and the inverse is
    accurate: the Drake closed loop started on ``x_d(t_a)`` tracks to nanoradians, an independent
    check of it.  The comparator (I/O linearization, a baseline) cannot follow such a move: its
    integrator gives up at the move, which the report says instead of losing the run."""
    out = tmp_path / "r.json"
    tic = time.perf_counter()
    code = cli.main(["run", "flexible-joint", "--quiet", "--json", str(out), "--reference",
                     '{"profile": "cycloidal", "t0": 1, "tf": 1.001, "y0": [0], "yf": [0.1]}'])
    assert time.perf_counter() - tic < 120  # was: 132 s and a traceback
    assert code == 0, capsys.readouterr().err
    report = json.loads(out.read_text())
    inverse, tracking = report["inverse"], report["tracking"]
    assert 0 < inverse["error_estimate"] <= 1e-5
    assert tracking["max_error_from_desired_state"][0] < 1e-6  # rad, on a 0.1 rad move
    assert report["baseline"]["max_error"] is None
    assert report["baseline"]["note"].startswith("failed: the simulation of")


def test_two_link_tiny_time_step_is_refused(capsys):
    line = _OneLine(capsys, ["run", "two-link", "--quiet", "--time-step", "1e-7"],
                    "time_step=1e-07 s")
    assert "samples" in line and "at most" in line


# ---- signals ------------------------------------------------------------------------------------


def _Spawn(*argv):
    env = dict(os.environ, PYTHONPATH=str(ROOT), STABLEINV_SHORT="1", MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-c", "import sys; from drake_stableinv.cli import "
                             "main; sys.exit(main(sys.argv[1:]))", *argv], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _WaitForMain(proc, timeout=60.0):
    """Block until ``cli.main`` has started in ``proc``: it catches SIGTERM from its first line on
    (``SigCgt`` in ``/proc/PID/status``), so a signal sent then comes while pydrake and scipy
    load, however loaded the machine (a fixed delay may still be in the interpreter's start-up,
    whose own ``KeyboardInterrupt`` no code of ours can catch)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{proc.pid}/status") as f:
                caught = next(int(ln.split()[1], 16) for ln in f if ln.startswith("SigCgt:"))
        except (OSError, StopIteration):
            caught = 0
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.01)
    raise AssertionError("cli.main did not start within a minute")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
@pytest.mark.parametrize(("sig", "after", "rc", "line"), [
    # while pydrake and scipy load: pydrake's extensions turn a KeyboardInterrupt in their
    # initialization into an ImportError (an internal error, exit 1) unless it is held back
    (signal.SIGINT, 0.0, 130, "drake-stableinv: interrupted"),
    (signal.SIGINT, 0.4, 130, "drake-stableinv: interrupted"),
    (signal.SIGINT, 1.0, 130, "drake-stableinv: interrupted"),
    (signal.SIGTERM, 0.4, 143, "drake-stableinv: terminated"),
])
def test_signals_at_start_are_one_line(sig, after, rc, line):
    proc = _Spawn("run", "flexible-joint", "--quiet")
    _WaitForMain(proc)
    time.sleep(after)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == rc, err
    assert err.strip().splitlines() == [line]


def test_sigint_during_the_run_is_one_line(tmp_path):
    """Ctrl-C once the run is under way (its first progress line printed)."""
    proc = _Spawn("run", "flexible-joint", "--json", str(tmp_path / "r.json"))
    first = proc.stderr.readline()  # blocks until the zero dynamics are done
    assert first.startswith("[drake-stableinv] zero dynamics")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[drake-stableinv]")]
    assert lines == ["drake-stableinv: interrupted"], err
    assert not (tmp_path / "r.json").exists()
