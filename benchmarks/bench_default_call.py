"""The phases of the DEFAULT nonlinear call (issue 17): adaptive mesh + closed-form tails, before
and after the rework of the tails and the tolerance table, side by side.

::

    python benchmarks/bench_default_call.py [--robot flexible-joint|two-link|cart-pole ...]
                                            [--tolerance 1e-2 ...] [--window given ...]
                                            [--repeats K]
                                            [--before REV | --no-before] [--json PATH]

The call is ``ComputeStableInverse(plant, reference, context=..., output_port_index="y",
tolerance=tol)`` for the robots of :mod:`benchmarks.run` at the tolerances 1e-2, 1e-3, 1e-6 and
the default (``tolerance`` not given), once with ``window`` not given and once with the window of
a ``mesh="uniform"`` probe call (as ``benchmarks/run.py`` does).  Per call, process CPU time
(best of ``K`` warm calls):

- **total**: the whole call;
- **solve**: ``adaptive._SolveOn`` (the error-controlled mesh loop, every span);
- **tails**: ``adaptive._SolveWithTails`` without its ``_SolveOn`` calls (the closed forms, the
  junction criterion, the window check);
- **join**: ``assembly._JoinTails`` (the tails' cubic-Hermite pieces, their check through the
  Drake system);
- **table**: ``nonlinear._ToleranceTable`` (``info["tolerance_table"]``).

``before`` is the package as of commit ``REV`` (default: the commit the latest rework started from),
extracted with ``git archive`` into a temporary directory; ``before`` and ``after`` run in two
worker processes, each call alternated between them (the load of a shared machine drifts).  The
workers also return the answer of each case: ``u_d`` and ``x_d`` on 2000 points of the window,
``times``, and ``info`` (without timings); the driver prints the largest relative difference of
``u_d``/``x_d`` and every ``info`` leaf that differs beyond ``1e-9`` relative.

Progress to stderr, a markdown table to stdout, the numbers to ``--json PATH``.
"""

import argparse
import collections
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

__all__ = ["main"]

#: The commit the latest rework of the default call started from (what the mesh loop, the tails,
#: their join and the tolerance table keep instead of computing again); the rework of the tails
#: and the tolerance table before it started from 51285e76ac50e315ec21902ad1e627c17037a163.
BASE = "edaf57d3d98e903f8fa0973688f5cc5ff6472140"
ROBOTS = ("flexible-joint", "two-link", "cart-pole")
TOLERANCES = (1e-2, 1e-3, 1e-6, None)
PHASES = ("total", "solve", "tails", "join", "table")


# ------------------------------------------------------------------------------------------
# the worker: one version of the package, commands on stdin, JSON lines on stdout
# ------------------------------------------------------------------------------------------


def _Worker(package_root):
    if package_root:
        sys.path.insert(0, package_root)
    sys.path.insert(1 if package_root else 0, str(ROOT))
    import drake_stableinv as dsi
    from benchmarks.run import MakeRobot
    from drake_stableinv.inversion import adaptive, assembly, nonlinear

    acc = collections.defaultdict(float)
    depth = {"solve": 0}

    def timed(module, name, key, inner=None):
        orig = getattr(module, name)

        def wrapped(*a, **k):
            tic = time.process_time()
            if inner:
                depth[inner] += 1
            try:
                return orig(*a, **k)
            finally:
                if inner:
                    depth[inner] -= 1
                acc[key] += time.process_time() - tic
        setattr(module, name, wrapped)

    timed(adaptive, "_SolveOn", "solve", inner="solve")
    timed(adaptive, "_SolveWithTails", "tails_incl")
    timed(assembly, "_JoinTails", "join")
    timed(nonlinear, "_ToleranceTable", "table")
    # every module that imported them by name
    for mod in list(sys.modules.values()):
        if getattr(mod, "__name__", "").startswith("drake_stableinv"):
            for module, name in ((adaptive, "_SolveWithTails"), (assembly, "_JoinTails"),
                                 (nonlinear, "_ToleranceTable")):
                if mod is not module and hasattr(mod, name):
                    setattr(mod, name, getattr(module, name))

    robots, windows = {}, {}

    def robot_of(name):
        if name not in robots:
            robot = MakeRobot(name)
            probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                             output_port_index="y", method="auto",
                                             mesh="uniform")
            robots[name] = robot
            windows[name] = tuple(float(t) for t in probe.window)
        return robots[name]

    def call(cmd):
        robot = robot_of(cmd["robot"])
        kw = {} if cmd["tolerance"] is None else {"tolerance": cmd["tolerance"]}
        if cmd["given"]:
            kw["window"] = windows[cmd["robot"]]
        return dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                        output_port_index="y", **kw)

    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd["op"] == "time":
            best = {}
            for _ in range(cmd["repeats"]):
                acc.clear()
                tic = time.process_time()
                call(cmd)
                acc["total"] = time.process_time() - tic
                acc["tails"] = acc["tails_incl"] - acc["solve"]
                for k in PHASES:
                    best[k] = min(best.get(k, math.inf), acc[k])
            out = best
        else:  # the answer
            res = call(cmd)
            t = np.linspace(res.window[0], res.window[1], 2000)
            info = {k: v for k, v in res.info.items() if k != "nu_d" and "time" not in k}
            out = {"u": np.column_stack([res.u_d.value(s).ravel() for s in t]).tolist(),
                   "x": np.column_stack([res.x_d.value(s).ravel() for s in t]).tolist(),
                   "times": np.asarray(res.times).tolist(), "window": list(res.window),
                   "info": json.loads(json.dumps(info, default=_Plain))}
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()


def _Plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return repr(v)


# ------------------------------------------------------------------------------------------
# the driver
# ------------------------------------------------------------------------------------------


class _Version:
    def __init__(self, label, package_root):
        args = [sys.executable, str(Path(__file__).resolve()), "--worker"]
        if package_root:
            args += ["--package-root", package_root]
        env = dict(os.environ, PYTHONPATH=package_root or str(ROOT))
        self.label = label
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=env, cwd=str(ROOT))

    def Ask(self, **cmd):
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.label} worker died")
        return json.loads(line)

    def Close(self):
        self.proc.stdin.close()
        self.proc.wait()


def _Extract(rev, into):
    """``drake_stableinv`` as of ``rev`` into the directory ``into``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "drake_stableinv"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", into], input=archive, check=True)


def _InfoDiffs(a, b, path="", rtol=1e-9):
    """The leaves of two JSON trees that differ beyond ``rtol`` (relative to the larger)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if "runtime" in k or k.endswith("time_s"):  # timings
                continue
            if k not in a or k not in b:
                out.append((f"{path}/{k}", a.get(k, "<missing>"), b.get(k, "<missing>")))
            else:
                out += _InfoDiffs(a[k], b[k], f"{path}/{k}", rtol)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [(path, f"len {len(a)}", f"len {len(b)}")]
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += _InfoDiffs(x, y, f"{path}[{i}]", rtol)
        return out
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and \
            not isinstance(a, bool) and not isinstance(b, bool):
        if a == b or abs(a - b) <= rtol * max(abs(a), abs(b)):
            return []
        return [(path, a, b)]
    return [] if a == b else [(path, a, b)]


def _RelDiff(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return math.inf
    scale = np.maximum(np.abs(a).max(axis=1, keepdims=True), 1e-300)
    return float((np.abs(a - b) / scale).max())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", action="append", choices=ROBOTS)
    parser.add_argument("--tolerance", action="append", type=float)
    parser.add_argument("--window", action="append", choices=("default", "given"),
                        help="the window cases (default: both)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--before", default=BASE)
    parser.add_argument("--no-before", action="store_true")
    parser.add_argument("--json")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--package-root", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return _Worker(args.package_root)
    robots = args.robot or list(ROBOTS)
    tols = args.tolerance or list(TOLERANCES)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        versions = [_Version("after", None)]
        if not args.no_before:
            _Extract(args.before, tmp)
            versions.insert(0, _Version("before", tmp))
        try:
            for name in robots:
                for tol in tols:
                    for given in [w == "given" for w in args.window or ("default", "given")]:
                        case = {"op": "time", "robot": name, "tolerance": tol, "given": given}
                        row = {"robot": name, "tolerance": tol, "window_given": given}
                        answers = {v.label: v.Ask(**dict(case, op="answer")) for v in versions}
                        best = {v.label: {k: math.inf for k in PHASES} for v in versions}
                        for _ in range(args.repeats):  # alternated, one call each
                            for v in versions:
                                t = v.Ask(**dict(case, repeats=1))
                                for k in PHASES:
                                    best[v.label][k] = min(best[v.label][k], t[k])
                        row.update(best)
                        if "before" in answers:
                            a, b = answers["before"], answers["after"]
                            row["u_d_rel_diff"] = _RelDiff(a["u"], b["u"])
                            row["x_d_rel_diff"] = _RelDiff(a["x"], b["x"])
                            row["info_diffs"] = [list(map(str, d)) for d in
                                                 _InfoDiffs(a["info"], b["info"])]
                            row["info_leaves_not_bitwise"] = len(_InfoDiffs(a["info"], b["info"],
                                                                            rtol=0.0))
                            row["same_times"] = len(a["times"]) == len(b["times"]) and bool(
                                np.allclose(a["times"], b["times"], rtol=0, atol=1e-12))
                        rows.append(row)
                        _Progress(row)
        finally:
            for v in versions:
                v.Close()
    print(_Markdown(rows))
    if args.json:
        load = os.getloadavg()
        Path(args.json).write_text(json.dumps({"rows": rows, "loadavg": load,
                                               "repeats": args.repeats,
                                               "before": None if args.no_before else args.before},
                                              indent=1))
    return 0


def _Tails(t):
    return t["tails"] + t["join"] + t["table"]


def _Progress(row):
    after = row["after"]
    msg = (f"[{row['robot']} tol {row['tolerance']} window {'given' if row['window_given'] else 'default'}]"
           f" after: total {after['total'] * 1e3:.2f} ms, tails+join+table "
           f"{_Tails(after) * 1e3:.2f} ms")
    if "before" in row:
        before = row["before"]
        msg += (f"; before: total {before['total'] * 1e3:.2f}, tails+join+table "
                f"{_Tails(before) * 1e3:.2f} ms; u_d diff {row['u_d_rel_diff']:.2g}, x_d "
                f"{row['x_d_rel_diff']:.2g}, same samples {row['same_times']}, "
                f"{len(row['info_diffs'])} info diffs ({row['info_leaves_not_bitwise']} leaves "
                "not bitwise equal)")
        for d in row["info_diffs"][:5]:
            msg += f"\n    {d[0]}: {d[1]} -> {d[2]}"
    print(msg, file=sys.stderr, flush=True)


def _Markdown(rows):
    has_before = any("before" in r for r in rows)
    head = ["robot", "tol", "window", "total [ms]", "solve", "tails", "join", "table",
            "tails+join+table"]
    if has_before:
        head += ["before: total", "tails", "join", "table", "tails+join+table", "ratio",
                 "u_d diff", "x_d diff", "info diffs"]
    out = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in rows:
        a = r["after"]
        cells = [r["robot"], "default" if r["tolerance"] is None else f"{r['tolerance']:g}",
                 "given" if r["window_given"] else "default"]
        cells += [f"{a[k] * 1e3:.2f}" for k in PHASES] + [f"{_Tails(a) * 1e3:.2f}"]
        if has_before:
            b = r["before"]
            cells += [f"{b[k] * 1e3:.2f}" for k in ("total", "tails", "join", "table")]
            cells += [f"{_Tails(b) * 1e3:.2f}", f"{_Tails(b) / max(_Tails(a), 1e-9):.1f}x",
                      f"{r['u_d_rel_diff']:.1g}", f"{r['x_d_rel_diff']:.1g}",
                      str(len(r["info_diffs"]))]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
