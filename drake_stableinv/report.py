"""The report of a run: a JSON object (DESIGN.md section 3), the versions, and writing it."""

import dataclasses
import json
import os
import platform
import sys

import numpy as np

__all__ = ["Versions", "WriteReport"]


def Versions():
    """Versions of the package, drake and python (report key ``versions``)."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"package": v("drake-stableinv"), "drake": v("drake"), "python": platform.python_version()}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    return obj


def WriteReport(report, path):
    """Write ``report`` as JSON (indented, numpy values converted, no NaN) to ``path``.

    Parameters
    ----------
    report : dict
    path : str
        File to write (its folder is created), or ``"-"`` for stdout.
    """
    text = json.dumps(_jsonable(report), indent=2, allow_nan=False)
    if path == "-":
        sys.stdout.write(text + "\n")
    else:
        directory = os.path.dirname(os.path.abspath(path))
        os.makedirs(directory, exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            f.write(text + "\n")
