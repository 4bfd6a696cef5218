"""``pip wheel .`` gives a wheel that a clean virtual environment installs and runs on its own.

Slow (1.5-3 min: a fresh venv downloads and installs drake, numpy, scipy and matplotlib, about
530 MB).  The wheel is built from the checkout exactly as a user would (``pip wheel . --no-deps``);
it must hold every module of the package and nothing else (a stale ``build/`` would show here),
declare the dependencies of ``pyproject.toml`` and the console script.  A new venv made from the
base interpreter (no ``--system-site-packages``: what a user has) installs it, and
``drake-stableinv run flexible-joint`` runs in an empty folder with no ``PYTHONPATH``: the package
is imported from the venv, the folder ends with only the report and the figure, and the report
reproduces the thesis's Chapter 5 (Table 5.2 and the numbers of the design notes), the same
check as the main job.
"""

import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
VERSION = PYPROJECT["project"]["version"]
#: Table 5.2 of the thesis (printed to two decimals), the upper-half-plane eigenvalues.
TABLE_5_2 = [-1.40 + 22.76j, -1.41 + 22.82j, 6.12 + 29.84j, -9.91 + 27.47j]


def _Run(cmd, *, timeout, **kwargs):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert proc.returncode == 0, f"{cmd} failed:\n{(proc.stdout + proc.stderr)[-4000:]}"
    return proc.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    dist = tmp_path_factory.mktemp("dist")
    _Run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--disable-pip-version-check",
          "-w", str(dist)], cwd=ROOT, timeout=600)
    wheels = list(dist.glob("drake_stableinv-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def test_the_wheel_holds_the_package_and_its_metadata(wheel):
    assert wheel.name == f"drake_stableinv-{VERSION}-py3-none-any.whl"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        info = f"drake_stableinv-{VERSION}.dist-info"
        metadata = zf.read(f"{info}/METADATA").decode()
        entry_points = zf.read(f"{info}/entry_points.txt").decode()
    modules = sorted(n for n in names if not n.startswith(info))
    on_disk = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "drake_stableinv").rglob("*")
                     if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc")
    assert modules == on_disk  # every module, no test / notebook / docs file, nothing stale
    requires = sorted(line.split(": ", 1)[1].replace(" ", "") for line in metadata.splitlines()
                      if line.startswith("Requires-Dist:") and "extra ==" not in line)
    wanted = [d.replace(" ", "") for d in PYPROJECT["project"]["dependencies"]]

    def normal(spec):  # "drake>=1.58,<2" and "drake<2,>=1.58" are the same requirement
        name = spec.split("<")[0].split(">")[0].split("=")[0]
        return name, sorted(spec[len(name):].split(","))

    assert sorted(map(normal, requires)) == sorted(map(normal, wanted))
    assert "Requires-Python: >=3.12" in metadata
    assert "drake-stableinv = drake_stableinv.cli:main" in entry_points


def test_a_clean_venv_installs_the_wheel_and_runs_the_main_job(wheel, tmp_path):
    venv = tmp_path / "venv"
    work = tmp_path / "empty"
    work.mkdir()
    # A user's shell: no PYTHONPATH into the checkout (pip would take the checkout's
    # drake_stableinv.egg-info for an installed copy), the venv first on PATH.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "STABLEINV_SHORT",
                                                             "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(MPLBACKEND="Agg", PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    base = getattr(sys, "_base_executable", sys.executable)  # the interpreter behind any venv
    _Run([base, "-m", "venv", str(venv)], cwd=work, env=env, timeout=300)
    cfg = (venv / "pyvenv.cfg").read_text(encoding="utf-8")
    assert "include-system-site-packages = false" in cfg
    python = venv / "bin" / "python"
    _Run([str(python), "-m", "pip", "install", "--disable-pip-version-check", str(wheel)],
         cwd=work, env=env, timeout=1500)
    where = _Run([str(python), "-c", "import sys, drake_stableinv; "
                  "print(drake_stableinv.__file__); print(sys.path)"],
                 cwd=work, env=env, timeout=300).splitlines()
    assert Path(where[0]).is_relative_to(venv), where[0]
    assert str(ROOT) not in where[1]
    _Run([str(venv / "bin" / "drake-stableinv"), "run", "flexible-joint", "--json", "report.json",
          "--plot", "figure.png", "--quiet"], cwd=work, env=env, timeout=900)
    assert sorted(p.name for p in work.iterdir()) == ["figure.png", "report.json"]
    assert (work / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((work / "report.json").read_text(encoding="utf-8"))
    assert report["versions"]["package"] == VERSION
    ours = sorted((complex(re, im) for re, im in report["zero_dynamics_eigenvalues"] if im > 0),
                  key=lambda v: v.real)
    for printed, value in zip(sorted(TABLE_5_2, key=lambda v: v.real), ours, strict=True):
        assert abs(value.real - printed.real) <= 0.0051 and abs(value.imag - printed.imag) <= 0.0051
    inv, tracking = report["inverse"], report["tracking"]
    assert inv["method"] == "sweep"
    assert inv["u_d_peak"][0] == pytest.approx(7.440, abs=5e-4)
    assert inv["u_d_l2"] == pytest.approx(5.002, abs=5e-4)
    assert inv["preactuation_s"][0] == pytest.approx(0.713, abs=5e-4)
    assert inv["postactuation_s"][0] == pytest.approx(0.435, abs=5e-4)
    assert tracking["start_time"] == 0.5
    assert tracking["max_error"][0] == pytest.approx(1.805e-3, abs=5e-7)
    assert report["baseline"]["max_error"][0] > tracking["max_error"][0]
