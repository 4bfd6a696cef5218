"""Robustness studies: Monte-Carlo closed-loop runs over sampled parameters (thesis Ch. 4).

:func:`RunStudy` runs ``N`` closed-loop simulations of a robot whose physical parameters are
sampled around their nominal values (each chosen parameter multiplied by an independent
``1 + spread * U(-1, 1)``), with the controllers designed on the *nominal* model: the stable inverse
``(x_d, u_d)`` is computed once from the nominal model (the study is about the closed loop under
plant uncertainty), and so is the chapter's comparator (the baseline of the run report).  Each
sample records the per-output ``max |y - y_d|`` of stable inversion + PD feedback
(``max_error``) and of the baseline (``baseline_max_error``) on a uniform grid.  The cases
(what is simulated) are in :mod:`drake_stableinv.studies.cases`.

The samples are drawn in the calling process from ``numpy.random.default_rng(seed)`` (row ``i``
does not depend on ``N``) and each simulation is deterministic, so the rows are the same, bit for
bit, whatever the backend: ``"serial"``, ``"process"`` (a local ``concurrent.futures`` process pool,
``spawn`` context) or ``"dask"`` (a ``dask.distributed.Client``: the optional ``distributed``
extra).  Progress is reported through a callback (:class:`ProgressPrinter` prints to stderr at
most every few seconds).  :meth:`StudyResult.ToDataFrame` returns a tidy ``pandas`` table (the
optional ``pandas`` dependency); :meth:`StudyResult.ToReport` the JSON object of the
``drake-stableinv study`` command, which :func:`RunStudyCommand` runs.
"""

import concurrent.futures
import dataclasses
import multiprocessing
import os
import sys
import time as _time
import uuid
from dataclasses import dataclass, field

import numpy as np

from drake_stableinv.report import Versions
from drake_stableinv.studies._transport import Pack, Unpack
from drake_stableinv.studies.cases import STUDY_ROBOTS, MakeStudyCase, _CheckParameterNames

__all__ = [
    "BACKENDS",
    "STUDY_ROBOTS",
    "SampleParameters",
    "ProgressPrinter",
    "StudyResult",
    "RunStudy",
    "Summarize",
    "RunStudyCommand",
]

#: The execution backends of :func:`RunStudy`.
BACKENDS = ("serial", "process", "dask")


def SampleParameters(nominal, names, samples: int, spread: float, seed: int) -> list:
    """``samples`` parameter sets: each field of ``names`` times ``1 + spread * U(-1, 1)``.

    The draws come from ``numpy.random.default_rng(seed)`` as one ``(samples, len(names))`` array,
    so sample ``i`` is the same for every ``samples > i``.

    Parameters
    ----------
    nominal : dataclass instance
        The nominal parameters.
    names : sequence of str
        Fields of ``nominal`` to sample.
    samples : int
        Number of parameter sets, ``>= 1``.
    spread : float
        Relative half-width, ``0 <= spread < 1``.
    seed : int
        Seed of the generator, ``>= 0``.

    Returns
    -------
    list of dataclass instances (``dataclasses.replace`` of ``nominal``)
    """
    if isinstance(samples, bool) or int(samples) != samples or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if not (np.isfinite(spread) and 0.0 <= spread < 1.0):
        raise ValueError(f"spread must be in [0, 1), got {spread!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    _CheckParameterNames(nominal, names)
    rng = np.random.default_rng(int(seed))
    factors = 1.0 + float(spread) * rng.uniform(-1.0, 1.0, size=(int(samples), len(names)))
    out = []
    for row in factors:
        out.append(dataclasses.replace(
            nominal, **{n: float(getattr(nominal, n)) * float(f) for n, f in zip(names, row,
                                                                                   strict=True)}))
    return out


def _RunOne(case, prepared, index: int, params) -> dict:
    """One row (never raises for a failing sample: the error is recorded)."""
    row = {"sample": int(index), "parameters": dataclasses.asdict(params),
           "max_error": None, "baseline_max_error": None, "error": None}
    try:
        out = case.Simulate(prepared, params)
    except (ValueError, RuntimeError, ArithmeticError) as err:
        row["error"] = f"{type(err).__name__}: {err}"
        return row
    row["max_error"] = [float(v) for v in out["max_error"]]
    row["baseline_max_error"] = [float(v) for v in out["baseline_max_error"]]
    return row


# process-pool workers keep the case and the prepared data (sent once, by the initializer)
_WORKER = {}


def _InitWorker(case, packed):
    """Process-pool initializer: keep the case and the unpacked prepared data."""
    _WORKER["case"] = case
    _WORKER["prepared"] = Unpack(packed)


def _RunInWorker(index, params):
    """One row in a process-pool worker."""
    return _RunOne(_WORKER["case"], _WORKER["prepared"], index, params)


def _RunDaskTask(case, shipped, index, params):
    """One row in a Dask worker (the prepared data unpacked once per worker and study)."""
    token, packed = shipped
    entry = _WORKER.get("dask")  # (token, unpacked): one atomic read / write (worker threads)
    if entry is None or entry[0] != token:  # unpack once per worker and study
        entry = (token, Unpack(packed))
        _WORKER["dask"] = entry
    return _RunOne(case, entry[1], index, params)


class ProgressPrinter:
    """A progress callback ``(done, total)`` that prints one line to ``stream`` at most every
    ``interval`` seconds (and at the end, if it printed before), with an estimate of the time
    left.  Short runs print nothing.

    Parameters
    ----------
    label : str
        Prefix of the lines.
    interval : float
        Least time between lines [s].
    stream : file-like, optional
        Default: ``sys.stderr`` (at the time of printing).
    """

    def __init__(self, label: str = "study", interval: float = 2.0, stream=None):
        self._label = label
        self._interval = float(interval)
        self._stream = stream
        self._start = _time.perf_counter()
        self._last = self._start
        self._printed = False

    def __call__(self, done: int, total: int):
        now = _time.perf_counter()
        if (now - self._last < self._interval) and not (done == total and self._printed):
            return
        elapsed = now - self._start
        left = elapsed / done * (total - done) if done else float("nan")
        stream = self._stream if self._stream is not None else sys.stderr
        print(f"[drake-stableinv] {self._label}: {done}/{total} samples, {elapsed:.1f} s elapsed"
              + (f", ~{left:.0f} s left" if done < total else ""), file=stream, flush=True)
        self._last = now
        self._printed = True


@dataclass
class StudyResult:
    """The rows of a robustness study and their summary.

    Attributes
    ----------
    robot : str
    samples, seed : int
    spread : float
    backend : str
    parameter_names : tuple of str
    nominal_parameters : dict
    rows : list of dict
        One per sample, ordered by ``sample``: ``{"sample", "parameters", "max_error",
        "baseline_max_error", "error"}`` (``error`` is ``None`` or the failure message).
    nominal : dict or None
        ``{"max_error", "baseline_max_error"}`` of the nominal model.
    summary : dict
        :func:`Summarize` of the rows.
    settings : dict
        The case's simulation settings.
    runtime_s : float
        Wall time [s] (not part of the rows).
    """

    robot: str
    samples: int
    seed: int
    spread: float
    backend: str
    parameter_names: tuple
    nominal_parameters: dict
    rows: list
    nominal: dict | None
    summary: dict
    settings: dict = field(default_factory=dict)
    runtime_s: float = 0.0

    def ToReport(self) -> dict:
        """The ``drake-stableinv study`` JSON object."""
        return {
            "robot": self.robot,
            "samples": self.samples,
            "seed": self.seed,
            "spread": self.spread,
            "backend": self.backend,
            "sampled_parameters": list(self.parameter_names),
            "nominal_parameters": self.nominal_parameters,
            "settings": self.settings,
            "nominal": self.nominal,
            "rows": self.rows,
            "summary": self.summary,
            "runtime_s": self.runtime_s,
        }

    def ToDataFrame(self, tidy: bool = True):
        """The rows as a ``pandas.DataFrame``.

        Parameters
        ----------
        tidy : bool
            ``True``: one row per (sample, controller, output) with columns ``sample``,
            ``controller`` (``"stable_inversion"`` / ``"baseline"``), ``output``, ``max_error``
            and the sampled parameters.  ``False``: one row per sample, columns
            ``max_error_<i>``, ``baseline_max_error_<i>``, the sampled parameters and ``error``.

        Raises
        ------
        ImportError
            pandas is not installed (``pip install pandas``).
        """
        try:
            import pandas as pd
        except ImportError as err:  # pragma: no cover - exercised without pandas only
            raise ImportError("StudyResult.ToDataFrame needs pandas (pip install pandas, or the "
                              "'distributed' extra of drake-stableinv)") from err
        records = []
        for row in self.rows:
            params = {n: row["parameters"][n] for n in self.parameter_names}
            if tidy:
                for key, controller in (("max_error", "stable_inversion"),
                                        ("baseline_max_error", "baseline")):
                    values = row[key] if row[key] is not None else [np.nan] * self._Outputs()
                    for i, v in enumerate(values):
                        records.append({"sample": row["sample"], "controller": controller,
                                        "output": i, "max_error": v, **params})
            else:
                rec = {"sample": row["sample"], **params, "error": row["error"]}
                for key in ("max_error", "baseline_max_error"):
                    values = row[key] if row[key] is not None else [np.nan] * self._Outputs()
                    for i, v in enumerate(values):
                        rec[f"{key}_{i}"] = v
                records.append(rec)
        return pd.DataFrame.from_records(records)

    def _Outputs(self):
        for row in self.rows:
            if row["max_error"] is not None:
                return len(row["max_error"])
        return 1


def _Stats(values):
    """Per-output mean, std, min, median, 95th percentile and max of ``(k, p)`` values."""
    a = np.asarray(values, dtype=float)  # (k, p)
    return {
        "mean": [float(v) for v in a.mean(axis=0)],
        "std": [float(v) for v in a.std(axis=0)],
        "min": [float(v) for v in a.min(axis=0)],
        "median": [float(v) for v in np.median(a, axis=0)],
        "p95": [float(v) for v in np.percentile(a, 95, axis=0)],
        "max": [float(v) for v in a.max(axis=0)],
    }


def Summarize(rows, nominal=None) -> dict:
    """Per-output statistics over the successful rows.

    Parameters
    ----------
    rows : list of dict
        Rows of the study (``max_error``, ``baseline_max_error`` per output, ``error`` None on
        success).
    nominal : dict, optional
        The nominal plant's row, copied into the summary.

    Returns
    -------
    dict
        ``{"num_ok", "num_failed", "max_error": {"mean", "std", "min", "median", "p95", "max"},
        "baseline_max_error": {...}, "baseline_over_stable_inversion": {"median", "min"},
        "nominal": ...}``, every statistic a per-output list.
    """
    ok = [r for r in rows if r["error"] is None]
    out = {"num_ok": len(ok), "num_failed": len(rows) - len(ok), "nominal": nominal}
    if ok:
        si = np.array([r["max_error"] for r in ok])
        bl = np.array([r["baseline_max_error"] for r in ok])
        out["max_error"] = _Stats(si)
        out["baseline_max_error"] = _Stats(bl)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = bl / si
        out["baseline_over_stable_inversion"] = {
            "median": [float(v) for v in np.median(ratio, axis=0)],
            "min": [float(v) for v in ratio.min(axis=0)],
        }
    return out


def _Report(progress, done, total):
    """Call ``progress(done, total)`` if given."""
    if progress is not None:
        progress(done, total)


def RunStudy(case, *, samples: int, spread: float = 0.1, seed: int = 0, backend: str = "serial",
             client=None, workers: int | None = None, prepared=None, include_nominal: bool = True,
             progress=None) -> StudyResult:
    """Run a robustness study (see the module docstring).

    Parameters
    ----------
    case : TwoLinkStudy, FlexibleJointStudy or any study case
        See :mod:`drake_stableinv.studies.cases`.
    samples : int
        Number of sampled plants ``N``.
    spread : float
        Relative half-width of the uniform distribution of each sampled parameter (0.1: +-10 %).
    seed : int
    backend : {"serial", "process", "dask"}
    client : dask.distributed.Client, optional
        Required for ``"dask"``.
    workers : int, optional
        Processes of the ``"process"`` pool (default ``os.cpu_count()``).  The pool uses the
        ``spawn`` start method (safe with the threads of pydrake), so a script that runs it must
        guard its entry point with ``if __name__ == "__main__":``.  Dask workers must be able to
        import ``drake_stableinv`` (and the case's class).
    prepared : object, optional
        ``case.Prepare()`` computed before (reused across calls).
    include_nominal : bool
        Also simulate the nominal plant (``result.nominal``).
    progress : callable(done, total), optional
        E.g. :class:`ProgressPrinter`.

    Returns
    -------
    StudyResult

    Raises
    ------
    ValueError
        Bad arguments, an unknown backend, or ``"dask"`` without a client.
    ImportError
        ``"dask"`` without dask.distributed installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")
    if backend == "dask" and client is None:
        raise ValueError("the dask backend needs a dask.distributed.Client (client=...)")
    tic = _time.perf_counter()
    draws = SampleParameters(case.nominal, case.parameters, samples, spread, seed)
    if prepared is None:
        prepared = case.Prepare()
    # every backend simulates with the same trajectories, rebuilt from the same packed arrays
    # (bit-identical rows); the packed form is also what is shipped to the workers
    packed = Pack(prepared)
    prepared = Unpack(packed)
    nominal = None
    if include_nominal:
        row = _RunOne(case, prepared, -1, case.nominal)
        nominal = {"max_error": row["max_error"], "baseline_max_error": row["baseline_max_error"],
                   "error": row["error"]}
    rows = {}
    total = len(draws)
    if backend == "serial":
        for i, params in enumerate(draws):
            rows[i] = _RunOne(case, prepared, i, params)
            _Report(progress, len(rows), total)
    elif backend == "process":
        ctx = multiprocessing.get_context("spawn")
        n_workers = min(total, workers or os.cpu_count() or 1)
        with concurrent.futures.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx,
                                                    initializer=_InitWorker,
                                                    initargs=(case, packed)) as pool:
            futures = {pool.submit(_RunInWorker, i, p): i for i, p in enumerate(draws)}
            for fut in concurrent.futures.as_completed(futures):
                rows[futures[fut]] = fut.result()
                _Report(progress, len(rows), total)
    else:
        from dask.distributed import as_completed

        prepared_future = client.scatter((uuid.uuid4().hex, packed), broadcast=True)
        futures = [client.submit(_RunDaskTask, case, prepared_future, i, p, pure=False)
                   for i, p in enumerate(draws)]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            rows[index[fut.key]] = fut.result()
            _Report(progress, len(rows), total)
    ordered = [rows[i] for i in range(total)]
    settings = case.Settings() if hasattr(case, "Settings") else {}
    if isinstance(prepared, dict) and "method" in prepared:
        settings = {**settings, "inverse_method": prepared["method"]}
    return StudyResult(
        robot=case.name, samples=total, seed=int(seed), spread=float(spread), backend=backend,
        parameter_names=tuple(case.parameters),
        nominal_parameters=dataclasses.asdict(case.nominal), rows=ordered, nominal=nominal,
        summary=Summarize(ordered, nominal), settings=settings,
        runtime_s=_time.perf_counter() - tic)


def RunStudyCommand(robot: str, *, samples: int, spread: float = 0.1, seed: int = 0,
                    backend: str = "serial", scheduler: str | None = None,
                    workers: int | None = None, parameters: tuple[str, ...] | None = None,
                    start_time: float | None = None, end_time: float | None = None,
                    accuracy: float | None = None, method: str | None = None,
                    include_nominal: bool = True, quiet: bool = False) -> dict:
    """The ``drake-stableinv study`` command: a study of a built-in case, as its report.

    Parameters
    ----------
    robot : str
        A key of :data:`STUDY_ROBOTS`.
    samples : int
        Number of sampled plants ``N`` (``>= 1``).
    spread : float
        Relative half-width of the uniform distribution (0.1: +-10 %).
    seed : int
        Seed of the samples.
    backend : {"serial", "process", "dask"}
    scheduler : str, optional
        Address of a Dask scheduler (``backend="dask"``; default: a ``LocalCluster`` of
        ``workers`` single-threaded workers, closed at the end).
    workers : int, optional
        Processes of the process pool / the local Dask cluster (default: the CPUs).
    parameters : tuple of str, optional
        The parameters to sample (default: the case's masses, stiffness and damping).
    start_time, end_time : float, optional
        Simulated interval [s] (default: the case's).
    accuracy : float, optional
        Integrator accuracy (default: the case's).
    method : {"auto", "linear", "sweep", "min_energy"}, optional
        Inversion method of the nominal inverse (default ``"auto"``).
    include_nominal : bool
        Also simulate the nominal plant.
    quiet : bool
        No progress messages (otherwise on stderr).

    Returns
    -------
    dict
        :meth:`StudyResult.ToReport` with ``"versions"``.

    Raises
    ------
    ValueError
        A bad value (the message names the command-line option), or ``backend="dask"`` without
        dask.distributed installed.
    """
    if samples < 1:
        raise ValueError(f"--samples must be >= 1, got {samples}")
    settings = {"start_time": start_time, "end_time": end_time, "method": method}
    if accuracy is not None:
        if not (np.isfinite(accuracy) and accuracy > 0):
            raise ValueError(f"--accuracy must be > 0, got {accuracy}")
        settings["accuracy"] = accuracy
    if parameters:
        settings["parameters"] = tuple(parameters)
    case = MakeStudyCase(robot, **settings)
    if scheduler and backend != "dask":
        raise ValueError("--scheduler needs --backend dask")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    progress = None if quiet else ProgressPrinter(f"study {robot}")
    if not quiet:
        print(f"[drake-stableinv] study {robot}: nominal inverse and {samples} samples "
              f"({backend})", file=sys.stderr, flush=True)
    client, cluster = None, None
    if backend == "dask":
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as err:
            raise ValueError("--backend dask needs dask.distributed: pip install "
                             "'drake-stableinv[distributed]'") from err
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, dashboard_address=None)
            client = Client(cluster)
    try:
        result = RunStudy(case, samples=samples, spread=spread, seed=seed, backend=backend,
                          client=client, workers=workers, include_nominal=include_nominal,
                          progress=progress)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    report = result.ToReport()
    report["versions"] = Versions()
    return report
