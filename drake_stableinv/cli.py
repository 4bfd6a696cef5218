"""The ``drake-stableinv`` command line (contract: DESIGN.md section 3, README).

::

    drake-stableinv run ROBOT [--set NAME=VALUE ...] [--reference JSON] [--gains JSON]
                              [--start-time T] [--json PATH|-] [--plot PATH.png] [--quiet]
                              [robot flags]
    drake-stableinv demo [--json PATH|-] [--plot PATH.png] [--quiet]
    drake-stableinv study ROBOT --samples N [options]

``ROBOT`` is one of :data:`ROBOTS`, each a subparser with its own flags.  A robot's chapter module
(:mod:`drake_stableinv.chapters`) provides ``Options`` (a frozen dataclass: ``params``,
``reference``, ``gains``, ``start_time`` and the robot's own settings), ``Run(options, progress)``,
``Report(experiment)``, ``Plot(experiment)`` and, for the arms, ``Animate(experiment, meshcat)``;
this module only parses, calls them and writes.  All argparse of the package is here.

Errors are one line on stderr, never a traceback: bad input (argparse's errors with a ``--help``
hint, a bad value, a failed inversion or simulation) exits 2; Ctrl-C at any point (also while the
libraries load: this module imports nothing heavy before :func:`main` runs) exits 130, SIGTERM
143; an unexpected exception (a bug) exits 1 with its type and message (``STABLEINV_DEBUG=1``
shows the traceback).  Output paths (``--json``, ``--plot``, ``--meshcat-html``) are checked
before anything is computed, and every file is written atomically
(:func:`drake_stableinv.report.AtomicWrite`).  Progress lines (``[drake-stableinv] ...``, on
stderr) come from the chapters and from the ``drake_stableinv`` logger (large inverses, long
simulations); ``--quiet`` silences them.
"""

import argparse
import dataclasses
import importlib
import json
import logging
import math
import numbers
import os
import signal
import sys

from drake_stableinv.exceptions import SimulationError, StableInversionError
from drake_stableinv.settings import LoadTyped

__all__ = ["main", "ROBOTS", "ApplySettings", "ParseJsonArgument"]

#: Robot name -> its chapter module.
ROBOTS = {
    "flexible-joint": "drake_stableinv.chapters.ch5",
    "two-link": "drake_stableinv.chapters.ch6",
    "space-robot": "drake_stableinv.chapters.ch7",
}
_METHODS = ("auto", "sweep", "min_energy", "linear")


class CliError(Exception):
    """A user error reported as one line on stderr."""


def ApplySettings(params, settings):
    """Return ``params`` (a frozen dataclass) with ``NAME=VALUE`` overrides applied.

    Parameters
    ----------
    params : dataclass instance
        The robot's parameters (its chapter's ``Options().params``).
    settings : list of str or None
        The ``--set`` items, ``"NAME=VALUE"`` with ``NAME`` a field of ``params``.

    Returns
    -------
    dataclass instance
        A copy with the overrides (``params`` itself when there are none).

    Raises
    ------
    CliError
        Unknown name (the message lists the valid ones) or a value that is not a number.
    """
    if not settings:
        return params
    fields = {f.name: f for f in dataclasses.fields(params)}
    changes = {}
    for item in settings:
        if "=" not in item:
            raise CliError(f"--set expects NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        name = name.strip()
        if name not in fields:
            raise CliError(f"unknown parameter {name!r}; valid names: {' '.join(fields)}")
        current = getattr(params, name)
        try:
            if isinstance(current, bool):
                parsed = value.strip().lower() in ("1", "true", "yes", "on")
            elif isinstance(current, int | float) and not isinstance(current, bool):
                parsed = type(current)(float(value)) if isinstance(current, float) else int(value)
            elif isinstance(current, str):
                parsed = value
            else:
                parsed = type(current)(json.loads(value))
        except (ValueError, TypeError, json.JSONDecodeError) as err:
            raise CliError(f"--set {name}: cannot parse {value!r} ({err})") from err
        if isinstance(parsed, float) and not math.isfinite(parsed):
            raise CliError(f"--set {name}: value must be finite, got {value!r}")
        changes[name] = parsed
    try:
        return dataclasses.replace(params, **changes)
    except (ValueError, TypeError) as err:
        raise CliError(f"--set: {err}") from err


def ParseJsonArgument(text, flag):
    """Parse a JSON object given inline or as a path to a JSON file.

    Parameters
    ----------
    text : str or None
        The flag's value: inline JSON (starting with ``{``) or a path to a JSON file.
    flag : str
        The flag's name, for the error message (e.g. ``"--gains"``).

    Returns
    -------
    dict or None
        None when ``text`` is None.

    Raises
    ------
    CliError
        Not JSON, or not a JSON object.
    """
    if text is None:
        return None
    source = text
    if not text.lstrip().startswith("{") and os.path.exists(text):
        if os.path.isdir(text):
            raise CliError(f"{flag}: {text!r} is a folder, not a JSON file")
        try:
            with open(text, encoding="utf-8") as f:
                source = f.read()
        except (OSError, UnicodeDecodeError) as err:
            raise CliError(f"{flag}: cannot read {text!r} ({err})") from err
    try:
        value = json.loads(source)
    except json.JSONDecodeError as err:
        raise CliError(f"{flag}: not a JSON object or a path to one ({err.msg})") from err
    if not isinstance(value, dict):
        raise CliError(f"{flag}: expected a JSON object, got {type(value).__name__}")
    return value


def _IsNumber(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _CheckReferenceSpec(spec):
    """The value types of a ``--reference`` object (its keys and ranges are checked by the
    chapter): ``t0``, ``tf`` numbers, ``y0``, ``yf`` numbers or lists of numbers, ``profile`` a
    string."""
    if spec is None:
        return None
    if "profile" in spec and not isinstance(spec["profile"], str):
        raise CliError(f"--reference: profile must be a string, got {spec['profile']!r}")
    for key in ("t0", "tf"):
        if key in spec and not (_IsNumber(spec[key]) and math.isfinite(spec[key])):
            raise CliError(f"--reference: {key} must be a finite number of seconds, got "
                           f"{json.dumps(spec[key])}")
    for key in ("y0", "yf"):
        if key not in spec:
            continue
        value = spec[key]
        items = value if isinstance(value, list) else [value]
        if not items or not all(_IsNumber(v) and math.isfinite(v) for v in items):
            raise CliError(f"--reference: {key} must be a finite number or a list of finite "
                           f"numbers, got {json.dumps(value)}")
    return spec


def _CheckOutputPath(path, flag):
    """``CliError`` unless ``path`` can be written (checked before anything is computed): not
    empty, not a folder, its folder a folder (or creatable: its nearest existing ancestor is a
    writable folder)."""
    if path is None or path == "-" and flag == "--json":
        return
    if path == "":
        raise CliError(f"{flag}: empty path; give a file name" + (" or - for stdout"
                                                                   if flag == "--json" else ""))
    full = os.path.abspath(path)
    if os.path.isdir(full) or path.endswith(os.sep):
        raise CliError(f"{flag}: {path!r} is a folder; give a file name")
    if os.path.exists(full):
        if os.path.isfile(full) and not os.access(full, os.W_OK):
            raise CliError(f"{flag}: {path!r} is not writable")
        folder = os.path.dirname(full)
        if os.path.isfile(full) and not os.access(folder, os.W_OK | os.X_OK):
            raise CliError(f"{flag}: cannot write in the folder {folder!r} (the file is replaced "
                           "atomically)")
        return
    folder = os.path.dirname(full)
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise CliError(f"{flag}: cannot create the folder of {path!r}: {folder!r} is a file")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CliError(f"{flag}: cannot write in the folder {folder!r}")


def _CheckFigureFormat(path):
    """``CliError`` unless matplotlib writes the format of ``path``'s extension."""
    if not path:
        return
    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    if ext not in formats:
        raise CliError(f"--plot: unknown figure format {ext!r}; use one of "
                       f"{', '.join(sorted(formats))}")


def _Progress(quiet):
    def progress(message):
        if not quiet:
            print(f"[drake-stableinv] {message}", file=sys.stderr, flush=True)

    return progress


# --------------------------------------------------------------------------------------------
# the parser
# --------------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line with a ``--help`` hint (exit 2)."""

    def error(self, message):
        """Print ``drake-stableinv: error: <message> (see <prog> --help)`` and exit 2.

        Parameters
        ----------
        message : str
            argparse's message.
        """
        message = " ".join(message.split())
        self.exit(2, f"drake-stableinv: error: {message} (see '{self.prog} --help')\n")


def _OutputFlags(parser):
    parser.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    parser.add_argument("--plot", metavar="PATH.png", help="write the figure")
    parser.add_argument("--quiet", action="store_true", help="no progress messages")


def _CommonRunFlags():
    common = _Parser(add_help=False)
    common.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override one parameter (thesis symbol); repeatable")
    common.add_argument("--reference", metavar="JSON",
                        help='reference output: {"profile", "t0", "tf", "y0", "yf"} or a JSON file')
    common.add_argument("--gains", metavar="JSON", help="feedback gains (robot specific) as JSON")
    common.add_argument("--start-time", type=float, default=None,
                        help="simulation start time [s] (plant at rest)")
    _OutputFlags(common)
    return common


def _MeshcatFlags(parser):
    parser.add_argument("--meshcat", action="store_true",
                        help="animate the simulated arm in Meshcat, served live on localhost "
                        "(waits for Enter when stdin is a terminal)")
    parser.add_argument("--meshcat-html", metavar="PATH", default=None,
                        help="write the Meshcat animation as a static HTML file")


def _FlexibleJointFlags(parser):
    parser.add_argument("--time-step", type=float, default=None, metavar="S",
                        help="sample step of a uniform grid for the inverse [s] (default: an "
                        "error-controlled grid)")


def _TwoLinkFlags(parser):
    parser.add_argument("--method", default="auto", choices=_METHODS,
                        help="stable-inversion method (default auto: the sweep)")
    parser.add_argument("--compare-methods", action="store_true",
                        help="also invert by the other nonlinear method and report the difference")
    parser.add_argument("--retune", action="store_true",
                        help="tune the computed-torque gains for this run (slow: a few hundred "
                        "simulations) instead of the stored ones")
    parser.add_argument("--time-step", type=float, default=None, metavar="S",
                        help="sample step of the inverse [s] (default 0.005)")
    parser.add_argument("--no-replay", action="store_true",
                        help="skip the open-loop replay of u_d")
    _MeshcatFlags(parser)


def _SpaceRobotFlags(parser):
    parser.add_argument("--solver", choices=("snopt", "ipopt"), default="snopt",
                        help="planning solver (default snopt)")
    parser.add_argument("--terms", type=int, default=None, metavar="N",
                        help="terms of the trajectory series (7.35) (default 3)")
    parser.add_argument("--plan-only", action="store_true", help="stop after planning")
    parser.add_argument("--planning-model", choices=("exact", "linear"), default=None,
                        help="plan on the exact model's nonlinear inverse (default) or on the "
                             "closed-form linear inverse (the thesis's method)")
    _MeshcatFlags(parser)


_ROBOT_FLAGS = {"flexible-joint": _FlexibleJointFlags, "two-link": _TwoLinkFlags,
                "space-robot": _SpaceRobotFlags}
_ROBOT_HELP = {
    "flexible-joint": "Chapter 5: the flexible-joint robot on a wobbly platform",
    "two-link": "Chapter 6: the two-link flexible arm against computed torque",
    "space-robot": "Chapter 7: planning and tracking of the free-floating flexible space robot",
}


class _LazyChoices:
    """The ``choices`` of an argument, taken from ``module.name`` when first needed (the study
    module loads pydrake: a command line that is not a study must not wait for it)."""

    def __init__(self, module, name):
        self._where = (module, name)
        self._values = None

    def _Values(self):
        if self._values is None:
            module, name = self._where
            self._values = tuple(sorted(getattr(importlib.import_module(module), name)))
        return self._values

    def __contains__(self, value):
        return value in self._Values()

    def __iter__(self):
        return iter(self._Values())


def _StudyParser(sub):
    module = "drake_stableinv.studies.robustness"
    p = sub.add_parser(
        "study", help="closed-loop robustness to sampled parameter uncertainty",
        description="Run N closed-loop simulations of ROBOT with its physical parameters sampled "
                    "uniformly within +-spread of their nominal values; the controllers are "
                    "designed on the nominal model.")
    # an explicit metavar: argparse would otherwise list (load) the choices when the parser is made
    p.add_argument("robot", choices=_LazyChoices(module, "STUDY_ROBOTS"), metavar="ROBOT",
                   help="which robot: %(choices)s")
    p.add_argument("--samples", type=int, required=True, help="number of sampled plants N")
    p.add_argument("--spread", type=float, default=0.1,
                   help="relative half-width of the uniform distribution (default 0.1: +-10%%)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    p.add_argument("--backend", choices=_LazyChoices(module, "BACKENDS"), default="serial",
                   metavar="BACKEND", help="%(choices)s: serial, a local process pool, or a Dask "
                   "cluster (default serial)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask scheduler address (default with --backend dask: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes of the process pool / local Dask cluster (default: CPUs)")
    p.add_argument("--parameters", metavar="NAMES",
                   help="comma-separated parameters to sample (default: masses, stiffness, damping)")
    p.add_argument("--start-time", type=float, default=None, help="simulation start [s]")
    p.add_argument("--end-time", type=float, default=None, help="simulation end [s]")
    p.add_argument("--accuracy", type=float, default=None, help="integrator accuracy")
    p.add_argument("--method", choices=_METHODS, default=None,
                   help="inversion method of the nominal inverse (default auto)")
    p.add_argument("--no-nominal", action="store_true", help="skip the nominal plant's run")
    p.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")


def _MakeParser():
    parser = _Parser(
        prog="drake-stableinv",
        description="Stable inversion of non-minimum-phase systems on Drake (thesis reproductions).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="invert, simulate and report one robot of the thesis")
    robots = run.add_subparsers(dest="robot", required=True, metavar="ROBOT",
                                title="robots", description=" | ".join(ROBOTS))
    common = _CommonRunFlags()
    for name in ROBOTS:
        p = robots.add_parser(name, parents=[common], help=_ROBOT_HELP[name],
                              description=_ROBOT_HELP[name])
        if _ROBOT_FLAGS[name] is not None:
            _ROBOT_FLAGS[name](p)
    demo = sub.add_parser("demo", help="linear stable inverse of a non-minimum-phase LTI system")
    _OutputFlags(demo)
    _StudyParser(sub)
    return parser


# --------------------------------------------------------------------------------------------
# the commands
# --------------------------------------------------------------------------------------------


def _Options(chapter, args, reference, gains):
    """The chapter's ``Options`` from the parsed flags (``--reference`` and ``--gains`` already
    read: ``reference`` and ``gains``, JSON objects or None)."""
    default = chapter.Options()
    changes = {
        "params": ApplySettings(default.params, args.set),
        "reference": reference,
        "gains": LoadTyped(type(default.gains), gains, name="--gains"),
        "start_time": args.start_time,
    }
    if args.robot == "flexible-joint" and args.time_step is not None:
        changes["time_step"] = args.time_step
    if args.robot == "two-link":
        changes.update(method=args.method, compare_methods=args.compare_methods,
                       retune=args.retune, replay=not args.no_replay)
        if args.time_step is not None:
            changes["time_step"] = args.time_step
    elif args.robot == "space-robot":
        changes.update(solver=args.solver, plan_only=args.plan_only)
        if args.planning_model is not None:
            changes["planning_model"] = args.planning_model
        if args.terms is not None:
            changes["terms"] = args.terms
    return dataclasses.replace(default, **changes)


def _Animate(chapter, exp, args, progress):
    """``--meshcat`` / ``--meshcat-html``: the chapter's animation, served or recorded."""
    from pydrake.geometry import Meshcat

    from drake_stableinv.visualization import WriteStaticHtml

    try:
        meshcat = Meshcat()
    except RuntimeError as err:
        raise CliError(f"cannot start Meshcat: {err}") from err
    chapter.Animate(exp, meshcat)
    if args.meshcat_html:
        progress(f"Meshcat animation written to {WriteStaticHtml(meshcat, args.meshcat_html)}")
    if args.meshcat:
        progress(f"Meshcat animation served at {meshcat.web_url()}")
        if getattr(sys.stdin, "isatty", lambda: False)():
            progress("press Enter to stop the Meshcat server")
            try:
                sys.stdin.readline()  # not input(): its prompt would go to stdout (--json -)
            except KeyboardInterrupt:
                pass
        else:
            progress("not waiting (stdin is not a terminal): the server stops when the program "
                     "exits")
    return meshcat


def _RunRobot(args, progress):
    from drake_stableinv.report import WriteFigure

    # the flags that need no model first: their errors come before the libraries load
    reference = _CheckReferenceSpec(ParseJsonArgument(args.reference, "--reference"))
    gains = ParseJsonArgument(args.gains, "--gains")
    chapter = _ImportModule(ROBOTS[args.robot])
    options = _Options(chapter, args, reference, gains)
    exp = chapter.Run(options, progress)
    report = chapter.Report(exp)
    if getattr(args, "meshcat", False) or getattr(args, "meshcat_html", None):
        _Animate(chapter, exp, args, progress)
    if args.plot:
        progress(f"figure written to {WriteFigure(chapter.Plot(exp), args.plot)}")
    return report


def _RunDemo(args, progress):
    demo = _ImportModule("drake_stableinv.chapters.demo")
    from drake_stableinv.report import WriteFigure

    exp = demo.Run(progress)
    report = demo.Report(exp)
    if args.plot:
        progress(f"figure written to {WriteFigure(demo.Plot(exp), args.plot)}")
    return report


def _RunStudy(args, progress):
    RunStudyCommand = _ImportModule("drake_stableinv.studies.robustness").RunStudyCommand

    parameters = None
    if args.parameters:
        parameters = tuple(s.strip() for s in args.parameters.split(",") if s.strip())
    return RunStudyCommand(
        args.robot, samples=args.samples, spread=args.spread, seed=args.seed,
        backend=args.backend, scheduler=args.scheduler, workers=args.workers,
        parameters=parameters, start_time=args.start_time, end_time=args.end_time,
        accuracy=args.accuracy, method=args.method, include_nominal=not args.no_nominal,
        quiet=args.quiet)


_SUMMARY = {
    "run": ("robot", "zero_dynamics_eigenvalues", "inverse", "tracking", "baseline"),
    "demo": ("robot", "zero_dynamics_eigenvalues", "inverse", "tracking", "baseline"),
    "study": ("robot", "samples", "seed", "backend", "summary"),
}


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread (so that atomic writes clean up) and reported."""


def _OnTerm(signum, frame):
    raise _Terminated()


def _ImportModule(name):
    """``importlib.import_module(name)`` with SIGINT and SIGTERM deferred until it is done.

    pydrake's extension modules catch a ``KeyboardInterrupt`` raised while they initialize, log
    it with its traceback and raise an ``ImportError`` instead, which an optional import may then
    swallow: a Ctrl-C or a SIGTERM while the libraries load would become an internal error, or be
    lost.  So while the module imports, the Python-level handlers only record a signal (they run
    in the main thread whichever thread the kernel delivered it to, and raise nothing); once the
    import is done the first recorded signal is handled by the previous handler, as a
    ``KeyboardInterrupt`` or :class:`_Terminated` that :func:`main` reports on one line.
    """
    pending = []

    def defer(signum, frame):
        pending.append(signum)

    previous = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, defer)
    except ValueError:  # not the main thread: no handlers to change
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        return importlib.import_module(name)
    try:
        module = importlib.import_module(name)
    except BaseException:
        if not pending:
            raise
        module = None
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if pending:
        signum, handler = pending[0], previous[pending[0]]
        if callable(handler):
            handler(signum, None)  # raises KeyboardInterrupt / _Terminated
        signal.raise_signal(signum)  # SIG_DFL: the default action
    return module


class _LogLines(logging.Handler):
    """The ``drake_stableinv`` logger's records as progress lines."""

    def __init__(self, progress):
        super().__init__(logging.INFO)
        self._progress = progress

    def emit(self, record):
        """Pass the record's message on as one progress line.

        Parameters
        ----------
        record : logging.LogRecord
        """
        self._progress(record.getMessage())


def _CheckOutputs(args):
    """Every output path of the command, before anything is computed."""
    _CheckOutputPath(getattr(args, "json", None), "--json")
    _CheckOutputPath(getattr(args, "plot", None), "--plot")
    _CheckOutputPath(getattr(args, "meshcat_html", None), "--meshcat-html")
    _CheckFigureFormat(getattr(args, "plot", None))


def _Execute(argv):
    """Parse, check the outputs, run and write: the exit status (errors as one line)."""
    try:
        args = _MakeParser().parse_args(argv)
    except SystemExit as done:  # argparse: --help (0) or an error already printed (2)
        return done.code if isinstance(done.code, int) else 2
    progress = _Progress(args.quiet)
    commands = {"run": _RunRobot, "demo": _RunDemo, "study": _RunStudy}
    log = logging.getLogger("drake_stableinv")
    handler = _LogLines(progress)
    log.addHandler(handler)
    level = log.level
    if log.getEffectiveLevel() > logging.INFO:
        log.setLevel(logging.INFO)
    try:
        _CheckOutputs(args)
        report = commands[args.command](args, progress)
        from drake_stableinv.report import Versions, WriteReport

        report.setdefault("versions", Versions())
        if args.json is not None:
            WriteReport(report, args.json)
        elif not args.quiet:
            WriteReport({k: report[k] for k in _SUMMARY[args.command] if k in report}, "-")
        return 0
    except (CliError, StableInversionError, SimulationError, ValueError, OSError) as err:
        print(f"drake-stableinv: error: {_OneLine(err)}", file=sys.stderr)
        return 2
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def _OneLine(err):
    """The message of ``err`` on one line (an ``OSError`` with its file name)."""
    text = str(err)
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        text = f"{err.strerror}: {err.filename!r}"
    return " ".join(text.split()) or type(err).__name__


def main(argv=None) -> int:
    """Entry point of the ``drake-stableinv`` console script.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 2 for bad input or a failed inversion or simulation (one line
        on stderr, also for argparse's errors), 130 when interrupted (Ctrl-C), 143 on SIGTERM, 1
        for an unexpected exception (one line; ``STABLEINV_DEBUG=1`` shows the traceback).
    """
    previous = None
    try:
        try:
            previous = signal.signal(signal.SIGTERM, _OnTerm)
        except ValueError:  # not the main thread: leave SIGTERM alone
            previous = None
        return _Execute(argv)
    except KeyboardInterrupt:
        print("drake-stableinv: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print("drake-stableinv: terminated", file=sys.stderr)
        return 143
    except (SystemExit, GeneratorExit):
        raise
    except Exception as err:  # a bug: still one line, the traceback on request
        if _CausedByInterrupt(err):  # e.g. pydrake's ImportError for a Ctrl-C in a late import
            print("drake-stableinv: interrupted", file=sys.stderr)
            return 130
        if os.environ.get("STABLEINV_DEBUG"):
            raise
        print(f"drake-stableinv: internal error: {type(err).__name__}: {_OneLine(err)} (please "
              "report it; STABLEINV_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _CausedByInterrupt(err):
    """Whether a ``KeyboardInterrupt`` is in the cause or context chain of ``err``."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
