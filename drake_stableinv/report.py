"""The report of a run (DESIGN.md section 3): versions, JSON conversion, and atomic file writes.

Every file the package writes (reports, figures, recordings) goes to a temporary file in the
destination's folder first and replaces the destination only when complete (``os.replace``), so
a failed write (a full disk, an interrupt) never leaves a truncated file in place of a good one.
"""

import contextlib
import dataclasses
import json
import os
import platform
import sys
import tempfile

import numpy as np

__all__ = ["Versions", "ToJson", "WriteReport", "WriteFigure", "WriteText", "AtomicWrite"]


def Versions():
    """Versions of the package, drake and python (report key ``versions``)."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"package": v("drake-stableinv"), "drake": v("drake"), "python": platform.python_version()}


def _Jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _Jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_Jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _Jsonable(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _Jsonable(dataclasses.asdict(obj))
    return obj


def ToJson(report) -> str:
    """``report`` as indented JSON text (numpy values converted; NaN and infinity refused).

    Parameters
    ----------
    report : dict

    Returns
    -------
    str

    Raises
    ------
    ValueError
        The report holds a non-finite number (a report is never written with NaN).
    """
    return json.dumps(_Jsonable(report), indent=2, allow_nan=False)


@contextlib.contextmanager
def AtomicWrite(path, mode="w"):
    """Open a temporary file beside ``path``; on success it replaces ``path`` (``os.replace``).

    On an exception (including ``KeyboardInterrupt``) the temporary file is removed and ``path``
    is left as it was; an ``OSError`` of the write (a full disk) is raised again as one that names
    ``path`` and says so (the original one is its ``__cause__``).  The folder of ``path`` is
    created if needed.

    Parameters
    ----------
    path : str or path-like
        The destination file.
    mode : {"w", "wb"}
        Text (UTF-8) or binary.

    Yields
    ------
    file object
        The open temporary file; its ``name`` is the temporary path.
    """
    path = os.path.abspath(os.fspath(path))
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path} is a folder; give a file name")
    if os.path.exists(path) and not os.path.isfile(path):
        # a device or a pipe (e.g. /dev/null): written in place, there is nothing to replace
        with open(path, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        return
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".",
                               suffix=".tmp")
    try:
        os.chmod(tmp, _FileMode(path))  # mkstemp's 0600 is not what a plain open() gives
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError) and err.errno is not None:
            # a full disk, a file size limit: say which file, and that the old one is intact
            kept = "the existing file is unchanged" if os.path.exists(path) else "nothing written"
            raise OSError(f"cannot write {path}: {err.strerror or err}; {kept}") from err
        raise


def _FileMode(path):
    """The mode of the file being replaced, or what ``open`` would create (0666 minus umask)."""
    try:
        return os.stat(path).st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def WriteText(path, text: str) -> str:
    """Write ``text`` to ``path`` atomically (:func:`AtomicWrite`).

    Parameters
    ----------
    path : str or path-like
    text : str

    Returns
    -------
    str
        The absolute path written.
    """
    with AtomicWrite(path) as f:
        f.write(text)
    return os.path.abspath(os.fspath(path))


def WriteReport(report, path):
    """Write ``report`` as JSON (:func:`ToJson`) to ``path``, atomically, or to stdout.

    Parameters
    ----------
    report : dict
    path : str
        File to write (its folder is created), or ``"-"`` for stdout.
    """
    text = ToJson(report) + "\n"
    if path == "-":
        sys.stdout.write(text)
    else:
        WriteText(path, text)


def WriteFigure(figure, path, dpi=None) -> str:
    """Save a matplotlib ``figure`` to ``path`` atomically (format from the file's extension).

    Parameters
    ----------
    figure : matplotlib.figure.Figure
    path : str or path-like
        E.g. ``out/figure.png``.
    dpi : float, optional
        Resolution of raster formats (default: the figure's own).

    Returns
    -------
    str
        The absolute path written.
    """
    fmt = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    with AtomicWrite(path, "wb") as f:
        figure.savefig(f, format=fmt, dpi=figure.dpi if dpi is None else dpi)
    return os.path.abspath(os.fspath(path))
