"""drake_stableinv.report: JSON conversion and atomic writes (a failed write keeps the old file)."""

import errno
import json
import os

import numpy as np
import pytest

from drake_stableinv import report


def test_json_conversion_and_no_nan():
    text = report.ToJson({"a": np.float64(1.5), "b": np.arange(3), "c": 1 + 2j, "d": (1, 2)})
    assert json.loads(text) == {"a": 1.5, "b": [0, 1, 2], "c": [1.0, 2.0], "d": [1, 2]}
    with pytest.raises(ValueError):
        report.ToJson({"x": float("nan")})


def test_failed_write_keeps_the_old_report(tmp_path, monkeypatch):
    path = tmp_path / "report.json"
    report.WriteReport({"good": 1}, str(path))
    assert json.loads(path.read_text()) == {"good": 1}

    def full_disk(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="cannot write .*report.json: No space left on device; "
                                      "the existing file is unchanged") as err:
        report.WriteReport({"new": list(range(10000))}, str(path))
    assert err.value.__cause__.errno == errno.ENOSPC  # the original error is kept as the cause
    assert json.loads(path.read_text()) == {"good": 1}  # untouched, not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]  # no temporary left
    with pytest.raises(ValueError):  # a NaN is refused before anything is written
        report.WriteReport({"bad": float("nan")}, str(path))
    assert json.loads(path.read_text()) == {"good": 1}


def test_mode_folders_devices_and_stdout(tmp_path, capsys):
    path = tmp_path / "sub" / "r.json"
    report.WriteReport({"a": 1}, str(path))  # the folder is created
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask  # as open() would create it
    os.chmod(path, 0o640)
    report.WriteReport({"a": 2}, str(path))
    assert os.stat(path).st_mode & 0o777 == 0o640  # a replaced file keeps its mode
    report.WriteReport({"a": 3}, os.devnull)  # a device is written in place
    with pytest.raises(IsADirectoryError):
        report.WriteReport({"a": 4}, str(tmp_path))
    report.WriteReport({"a": 5}, "-")
    assert json.loads(capsys.readouterr().out) == {"a": 5}


def test_figures_are_written_atomically_at_their_resolution(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1))
    fig.subplots().plot([0, 1])
    fig.set_dpi(50)
    path = report.WriteFigure(fig, tmp_path / "f.png")
    import matplotlib.image

    assert matplotlib.image.imread(path).shape[:2] == (50, 100)


def test_a_real_write_failure_keeps_the_old_report(tmp_path):
    """The same without a monkeypatch: a file size limit of 4 KiB (RLIMIT_FSIZE, as a full disk
    fails a write part-way, with EFBIG instead of ENOSPC) in a child process."""
    import subprocess
    import sys

    path = tmp_path / "report.json"
    report.WriteReport({"good": 1}, str(path))
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))\n"
        "from drake_stableinv import report\n"
        "try:\n"
        "    report.WriteReport({'new': list(range(10000))}, sys.argv[1])\n"
        "except OSError as err:\n"
        "    print(err)\n"
        "    sys.exit(3)\n"
    )
    run = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 3, run.stderr
    assert "File too large; the existing file is unchanged" in run.stdout
    assert json.loads(path.read_text()) == {"good": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
