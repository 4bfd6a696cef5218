"""The ``drake-stableinv`` command line (contract: DESIGN.md section 3, README).

::

    drake-stableinv run ROBOT [--set NAME=VALUE ...] [--reference JSON] [--gains JSON]
                              [--start-time T] [--json PATH|-] [--plot PATH.png] [--quiet]
    drake-stableinv demo [--json PATH|-] [--plot PATH.png] [--quiet]

``ROBOT`` is one of :data:`ROBOTS`.  Each robot's experiment module provides ``PARAMETERS`` (its
frozen parameter dataclass), ``Run(params, reference_spec, gains, start_time, progress,
plot_path, extra)`` returning the report dict, and ``ExtraArguments(parser)`` for its own flags.
Errors are one line on stderr and a non-zero exit status, never a traceback.
"""

import argparse
import dataclasses
import importlib
import json
import os
import sys

import numpy as np

from drake_stableinv.exceptions import StableInversionError
from drake_stableinv.report import Versions, WriteReport

__all__ = ["main", "ROBOTS", "ApplySettings", "ParseJsonArgument"]

#: Robot name -> experiment module.
ROBOTS = {
    "flexible-joint": "drake_stableinv.chapters.ch5",
    "two-link": "drake_stableinv.chapters.ch6",
    "space-robot": "drake_stableinv.chapters.ch7",
}


class CliError(Exception):
    """A user error reported as one line on stderr."""


def ApplySettings(params, settings):
    """Return ``params`` (a frozen dataclass) with ``NAME=VALUE`` overrides applied.

    Parameters
    ----------
    params : dataclass instance
        The robot's parameters (its ``PARAMETERS()``).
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
        if isinstance(parsed, float) and not np.isfinite(parsed):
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
        with open(text, encoding="utf-8") as f:
            source = f.read()
    try:
        value = json.loads(source)
    except json.JSONDecodeError as err:
        raise CliError(f"{flag}: not a JSON object or a path to one ({err.msg})") from err
    if not isinstance(value, dict):
        raise CliError(f"{flag}: expected a JSON object, got {type(value).__name__}")
    return value


def _Progress(quiet):
    def progress(message):
        if not quiet:
            print(f"[drake-stableinv] {message}", file=sys.stderr, flush=True)

    return progress


def _MakeParser(robot_modules):
    parser = argparse.ArgumentParser(
        prog="drake-stableinv",
        description="Stable inversion of non-minimum-phase systems on Drake (thesis reproductions).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="invert, simulate and report one robot of the thesis")
    run.add_argument("robot", choices=sorted(ROBOTS), help="which robot")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override one parameter (thesis symbol); repeatable")
    run.add_argument("--reference", metavar="JSON",
                     help='reference output: {"profile", "t0", "tf", "y0", "yf"} or a JSON file')
    run.add_argument("--gains", metavar="JSON", help="feedback gains (robot specific) as JSON")
    run.add_argument("--start-time", type=float, default=None,
                     help="simulation start time [s] (plant at rest)")
    run.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    run.add_argument("--plot", metavar="PATH.png", help="write the figure")
    run.add_argument("--quiet", action="store_true", help="no progress messages")
    for mod in robot_modules.values():
        if mod is not None and hasattr(mod, "ExtraArguments"):
            mod.ExtraArguments(run)
    demo = sub.add_parser("demo", help="linear stable inverse of a non-minimum-phase LTI system")
    demo.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    demo.add_argument("--plot", metavar="PATH.png", help="write the figure")
    demo.add_argument("--quiet", action="store_true", help="no progress messages")
    _AddStudyParser(sub)
    return parser


def _LoadRobotModules():
    mods = {}
    for name, path in ROBOTS.items():
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as err:
            if err.name is not None and err.name.startswith("drake_stableinv"):
                mods[name] = None
            else:
                raise
    return mods


def main(argv=None) -> int:
    """Entry point of the ``drake-stableinv`` console script.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 2 for bad input or a failed inversion (one line on stderr),
        130 when interrupted; ``study`` returns the study's own status.
    """
    mods = _LoadRobotModules()
    parser = _MakeParser(mods)
    args = parser.parse_args(argv)
    if args.command == "study":
        return args.handler(args)
    try:
        if args.command == "demo":
            from drake_stableinv.chapters import demo

            report = demo.Run(progress=_Progress(args.quiet), plot_path=args.plot)
        else:
            mod = mods[args.robot]
            if mod is None:
                raise CliError(f"robot {args.robot!r} is not available in this version")
            params = ApplySettings(mod.PARAMETERS(), args.set)
            report = mod.Run(
                params=params,
                reference_spec=ParseJsonArgument(args.reference, "--reference"),
                gains=ParseJsonArgument(args.gains, "--gains"),
                start_time=args.start_time,
                progress=_Progress(args.quiet),
                plot_path=args.plot,
                extra=args,
            )
        report.setdefault("versions", Versions())
        if args.json:
            WriteReport(report, args.json)
        elif not args.quiet:
            WriteReport(_Summary(report), "-")
        return 0
    except (CliError, StableInversionError, ValueError) as err:
        print(f"drake-stableinv: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drake-stableinv: interrupted", file=sys.stderr)
        return 130


# A private adapter from argparse to studies.robustness.RunStudyCommand (the lead's cli rewrite
# replaces it).
def _AddStudyParser(subparsers):
    """Add the ``study`` sub-command (its handler: :func:`_RunStudy`)."""
    from drake_stableinv.studies.robustness import BACKENDS, STUDY_ROBOTS

    p = subparsers.add_parser(
        "study", help="closed-loop robustness to sampled parameter uncertainty",
        description="Run N closed-loop simulations of ROBOT with its physical parameters sampled "
                    "uniformly within +-spread of their nominal values; the controllers are "
                    "designed on the nominal model.")
    p.add_argument("robot", choices=sorted(STUDY_ROBOTS), help="which robot")
    p.add_argument("--samples", type=int, required=True, help="number of sampled plants N")
    p.add_argument("--spread", type=float, default=0.1,
                   help="relative half-width of the uniform distribution (default 0.1: +-10%%)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    p.add_argument("--backend", choices=BACKENDS, default="serial",
                   help="serial, a local process pool, or a Dask cluster (default serial)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask scheduler address (default with --backend dask: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes of the process pool / local Dask cluster (default: CPUs)")
    p.add_argument("--parameters", metavar="NAMES",
                   help="comma-separated parameters to sample (default: masses, stiffness, damping)")
    p.add_argument("--start-time", type=float, default=None, help="simulation start [s]")
    p.add_argument("--end-time", type=float, default=None, help="simulation end [s]")
    p.add_argument("--accuracy", type=float, default=None, help="integrator accuracy")
    p.add_argument("--method", choices=("auto", "linear", "sweep", "min_energy"), default=None,
                   help="inversion method of the nominal inverse (default auto)")
    p.add_argument("--no-nominal", action="store_true", help="skip the nominal plant's run")
    p.add_argument("--json", metavar="PATH", help="write the report (- for stdout)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(handler=_RunStudy)
    return p


def _RunStudy(args) -> int:
    """Run ``study`` for parsed ``args``; errors: one line on stderr, status 2."""
    from drake_stableinv.studies.robustness import RunStudyCommand

    try:
        parameters = None
        if args.parameters:
            parameters = tuple(s.strip() for s in args.parameters.split(",") if s.strip())
        report = RunStudyCommand(
            args.robot, samples=args.samples, spread=args.spread, seed=args.seed,
            backend=args.backend, scheduler=args.scheduler, workers=args.workers,
            parameters=parameters, start_time=args.start_time, end_time=args.end_time,
            accuracy=args.accuracy, method=args.method, include_nominal=not args.no_nominal,
            quiet=args.quiet)
        if args.json:
            WriteReport(report, args.json)
        elif not args.quiet:
            WriteReport({k: report[k] for k in ("robot", "samples", "seed", "backend", "summary")},
                        "-")
        return 0
    except (ValueError, OSError) as err:
        print(f"drake-stableinv: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drake-stableinv: interrupted", file=sys.stderr)
        return 130


def _Summary(report):
    keys = ("robot", "zero_dynamics_eigenvalues", "inverse", "tracking", "baseline")
    return {k: report[k] for k in keys if k in report}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
