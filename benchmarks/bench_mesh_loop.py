"""The error-controlled mesh loop of the default nonlinear call (issue 17), before and after, side
by side in one run.

::

    python benchmarks/bench_mesh_loop.py [--robot flexible-joint|two-link|cart-pole ...]
                                         [--tolerance 1e-2 1e-3 1e-6 default ...] [--repeats K]
                                         [--base COMMIT] [--json PATH]

The default call ``ComputeStableInverse(plant, reference, context=..., output_port_index="y",
tolerance=tol)`` (adaptive mesh + closed-form tails) for each robot of :mod:`benchmarks.run`,
tolerance, and without / with ``window=`` (that of a ``mesh="uniform"`` probe call, as
:mod:`benchmarks.run` gives it), once with the mesh loop of the base commit (``--base``: its
``mesh.py`` and ``continuation.py`` and the mesh functions of ``adaptive.py``, read with ``git
show`` and patched in for every module that imported them; the closed-form tails and everything
else are this checkout's) and once with this checkout's, alternating, best of ``K`` process CPU
times each:

- **call**: the whole call;
- **solve_on**: the time in ``adaptive._SolveOn`` (the collocated solves with their mesh loop);
- **newton**: the Newton iterations in it (``newton._Newton``, shared by both variants);
- **overhead**: ``solve_on - newton`` per call (then the best of ``K``): the mesh loop's own
  cost (first grids, error estimates, remeshing, grids, boundary rows, starting iterates).

The answers of both variants are compared: ``u_d``, ``x_d`` at the sample times and between them
(relative to their peaks), the sample times, ``info["mesh"]`` (integers and lists equal, floats
relative) and the a-posteriori error estimate.  Progress to stderr, a markdown table to stdout,
the numbers to ``--json PATH``.
"""

import argparse
import functools
import json
import linecache
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import drake_stableinv as dsi  # noqa: E402
from benchmarks.run import ROBOTS, MakeRobot  # noqa: E402
from drake_stableinv.inversion import adaptive, continuation, mesh, newton  # noqa: E402

__all__ = ["OldMeshLoop", "Patched", "main"]

#: The commit before the mesh loop was made cheap (wave 4, branch wave4-refine).
BASE = "51285e7"
TOLERANCES = ("1e-2", "1e-3", "1e-6", "default")
#: Functions of adaptive.py that are not the mesh loop's (the closed-form tails, their window):
#: always this checkout's.
_NOT_MESH_LOOP = {"_SolveWithTails", "_WindowForTails", "_WindowError", "_Tails", "_Continued",
                  "_TailScales"}
#: Functions of mesh.py that only the tolerance table calls (tradeoff.py, with this checkout's
#: arguments): always this checkout's.
_TABLE_ONLY = {"_PredictedNodes", "_PredictedDensities"}
_ROOT = Path(__file__).resolve().parent.parent


def _Source(commit, module):
    path = f"drake_stableinv/inversion/{module}.py"
    return subprocess.run(["git", "-C", str(_ROOT), "show", f"{commit}:{path}"], check=True,
                          capture_output=True, text=True).stdout


def OldMeshLoop(commit=BASE):
    """``{(module, name): old function}``: every function of this checkout's ``mesh``,
    ``continuation`` and ``adaptive`` (its mesh functions) whose source differs at ``commit``,
    mapped to the version of ``commit`` (loaded as private modules that import each other)."""
    import inspect

    old = {}
    renames = {}
    for name in ("mesh", "continuation", "adaptive"):
        src = _Source(commit, name)
        for other, alias in renames.items():
            src = src.replace(f"drake_stableinv.inversion.{other} import",
                              f"{alias} import")
        alias = f"drake_stableinv.inversion._bench_old_{name}"
        mod = types.ModuleType(alias)
        mod.__file__ = f"<{commit}:{name}.py>"
        linecache.cache[mod.__file__] = (len(src), None, src.splitlines(True), mod.__file__)
        sys.modules[alias] = mod
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)  # noqa: S102
        renames[name] = alias
        old[name] = mod
    patch = {}
    for name, new_mod in (("mesh", mesh), ("continuation", continuation),
                          ("adaptive", adaptive)):
        for attr, fn in vars(new_mod).items():
            if not inspect.isfunction(fn) or fn.__module__ != new_mod.__name__:
                continue
            if (name == "adaptive" and attr in _NOT_MESH_LOOP) or (
                    name == "mesh" and attr in _TABLE_ONLY):
                continue
            old_fn = getattr(old[name], attr, None)
            if old_fn is None or inspect.getsource(old_fn) == inspect.getsource(fn):
                continue
            patch[(new_mod.__name__, attr)] = old_fn
    return patch


class Patched:
    """Context manager: every binding of the patched functions in the loaded ``drake_stableinv``
    modules (their own modules and those that imported them) replaced, restored on exit."""

    def __init__(self, patch):
        self._by_id = {}
        for (mod_name, attr), fn in patch.items():
            self._by_id[id(getattr(sys.modules[mod_name], attr))] = fn
        self._undo = []

    def __enter__(self):
        for mod in list(sys.modules.values()):
            if not getattr(mod, "__name__", "").startswith("drake_stableinv"):
                continue
            for attr, value in list(vars(mod).items()):
                fn = self._by_id.get(id(value))
                if fn is not None and fn is not value:
                    self._undo.append((mod, attr, value))
                    setattr(mod, attr, fn)
        return self

    def __exit__(self, *exc):
        for mod, attr, value in reversed(self._undo):
            setattr(mod, attr, value)
        self._undo.clear()


class _Clock:
    """Process CPU time spent in the wrapped functions (outermost calls only)."""

    def __init__(self):
        self.total, self._depth = 0.0, 0

    def Wrap(self, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self._depth += 1
            t = time.process_time() if self._depth == 1 else None
            try:
                return fn(*args, **kwargs)
            finally:
                self._depth -= 1
                if t is not None:
                    self.total += time.process_time() - t
        return timed


def _Call(robot, tol, window):
    kw = {} if tol == "default" else {"tolerance": float(tol)}
    if window is not None:
        kw["window"] = window
    return dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                    output_port_index="y", **kw)


def _Measure(robot, tol, window, variants, repeats, cont_mods):
    """Per variant ``{"call_s", "solve_on_s", "newton_s", "overhead_s"}`` (best of ``repeats``,
    alternating) and the last result."""
    best = {name: {} for name in variants}
    results = {}
    for k in range(repeats + 1):
        for name, patch in variants.items():
            solve_on, iters = _Clock(), _Clock()
            full = dict(patch)
            key = (adaptive.__name__, "_SolveOn")
            full[key] = solve_on.Wrap(patch.get(key, adaptive._SolveOn))
            saved = [(mod, mod._Newton) for mod in cont_mods]
            for mod in cont_mods:  # the Newton iterations, as either variant calls them
                mod._Newton = iters.Wrap(newton._Newton)
            try:
                with Patched(full):
                    t = time.process_time()
                    results[name] = _Call(robot, tol, window)
                    call = time.process_time() - t
            finally:
                for mod, fn in saved:
                    mod._Newton = fn
            if k == 0:
                continue  # warm-up
            row = {"call_s": call, "solve_on_s": solve_on.total, "newton_s": iters.total,
                   "overhead_s": solve_on.total - iters.total}
            for key_, v in row.items():
                best[name][key_] = min(best[name].get(key_, np.inf), v)
    return best, results


def _Compare(a, b):
    """How far result ``b`` is from ``a``: relative differences of ``u_d``, ``x_d`` (at the
    samples and midway), of the times, of ``info["mesh"]``'s floats; whether its integers and
    lists are equal."""
    out = {"same_times": bool(a.times.shape == b.times.shape)}
    if not out["same_times"]:
        return out
    out["times_max_diff"] = float(np.abs(a.times - b.times).max())
    t = np.concatenate([a.times, 0.5 * (a.times[1:] + a.times[:-1])])
    for name in ("u_d", "x_d"):
        va = np.asarray(getattr(a, name).vector_values(t))
        vb = np.asarray(getattr(b, name).vector_values(t))
        out[f"{name}_rel_diff"] = float(np.abs(va - vb).max() / max(np.abs(va).max(), 1e-300))
    ma, mb = a.info["mesh"], b.info["mesh"]
    exact, rel = True, 0.0
    for key in set(ma) | set(mb):
        x, y = ma.get(key), mb.get(key)
        if isinstance(x, float) and isinstance(y, float):
            rel = max(rel, abs(x - y) / max(abs(x), 1e-300))
        elif isinstance(x, list) and x and isinstance(x[0], list):
            rel = max([rel] + [abs(p - q) / max(abs(p), 1e-300)
                               for u, v in zip(x, y, strict=True)
                               for p, q in zip(u, v, strict=True)])
        else:
            exact = exact and x == y
    out["mesh_equal"] = exact
    out["mesh_float_rel_diff"] = rel
    ea, eb = getattr(a, "error_estimate", None), getattr(b, "error_estimate", None)
    if ea is not None and eb is not None:
        out["error_estimate_rel_diff"] = abs(ea - eb) / max(abs(ea), 1e-300)
    return out


def main(argv=None):
    """Run the comparison (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", action="append", choices=ROBOTS)
    parser.add_argument("--tolerance", nargs="+", default=list(TOLERANCES))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--base", default=BASE)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    patch = OldMeshLoop(args.base)
    old_cont = sys.modules["drake_stableinv.inversion._bench_old_continuation"]
    variants = {"before": patch, "after": {}}
    rows = []
    for name in args.robot or ROBOTS:
        robot = MakeRobot(name)
        probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                         output_port_index="y", method="auto", mesh="uniform")
        window = tuple(float(t) for t in probe.window)
        for tol in args.tolerance:
            for given in (False, True):
                print(f"{name} tol {tol} window {'given' if given else 'default'}",
                      file=sys.stderr, flush=True)
                best, res = _Measure(robot, tol, window if given else None, variants,
                                     args.repeats, (continuation, old_cont))
                row = {"robot": name, "tolerance": tol, "window_given": given,
                       "nodes": res["after"].info["mesh"]["nodes"],
                       "passes": res["after"].info["mesh"]["passes"],
                       "before": best["before"], "after": best["after"],
                       "overhead_ratio": best["before"]["overhead_s"]
                       / max(best["after"]["overhead_s"], 1e-12),
                       "call_ratio": best["before"]["call_s"] / best["after"]["call_s"],
                       "answer": _Compare(res["before"], res["after"])}
                rows.append(row)
    print("| robot | tol | window | nodes | passes | overhead before [ms] | after [ms] | ratio | "
          "newton [ms] | call before [ms] | after [ms] | u_d rel diff | mesh equal |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        b, a, ans = r["before"], r["after"], r["answer"]
        print(f"| {r['robot']} | {r['tolerance']} | {'given' if r['window_given'] else 'default'}"
              f" | {r['nodes']} | {r['passes']} | {1e3 * b['overhead_s']:.2f} | "
              f"{1e3 * a['overhead_s']:.2f} | {r['overhead_ratio']:.2f} | "
              f"{1e3 * a['newton_s']:.2f} | {1e3 * b['call_s']:.1f} | {1e3 * a['call_s']:.1f} | "
              f"{ans.get('u_d_rel_diff', float('nan')):.1e} | {ans.get('mesh_equal')} |")
    if args.json:
        args.json.write_text(json.dumps({"base": args.base, "repeats": args.repeats,
                                         "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
