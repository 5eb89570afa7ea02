"""`pip install .` (not editable) gives a working package: build the wheel, install it into a scratch folder and run
`list` and `detailize` from outside the checkout, with the shipped data found inside the installed package.

The wheel is built from a copy of the sources (so no build/ or egg-info lands in the checkout) with the running
venv's setuptools (``--no-build-isolation``: no network; torch requires setuptools, so it is there). ~25 s.
"""
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

import artdeco_lite

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_package_list_names_every_subpackage_and_data_folder():
    """pyproject lists packages explicitly (data/ is mapped in): a new subpackage or data folder must be added."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    code = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "artdeco_lite").rglob("__init__.py")}
    data = {"artdeco_lite.data"} | {"artdeco_lite.data." + ".".join(d.relative_to(ROOT / "data").parts)
                                    for d in (ROOT / "data").rglob("*") if d.is_dir()}  # nested too
    data |= {".".join(d.relative_to(ROOT).parts) for d in (ROOT / "artdeco_lite").rglob("*")  # e.g. configs/
             if d.is_dir() and d.name != "__pycache__" and not (d / "__init__.py").exists()}
    assert listed == code | data, f"missing: {sorted(code | data - listed)}; extra: {sorted(listed - code - data)}"
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"artdeco_lite.data": "data"}


def test_one_version_source_and_an_spdx_license():
    project = PYPROJECT["project"]
    assert "version" not in project and project["dynamic"] == ["version"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "artdeco_lite.__version__"}
    assert project["license"] == "MIT"  # SPDX string (PEP 639), needs setuptools >= 77
    assert PYPROJECT["build-system"]["requires"] == ["setuptools>=77"]


def _setuptools_major() -> int:
    try:
        import setuptools
    except ImportError:
        return 0
    return int(setuptools.__version__.split(".")[0])


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(scratch folder with the installed wheel, wheel path, an env that imports only that copy)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".tmp_*")
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("artdeco_lite", "data"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    # The venv's setuptools (torch requires one) builds offline; an older one than the build-system asks for:
    # let pip fetch setuptools>=77 into an isolated build environment instead.
    offline = ["--no-build-isolation"] if _setuptools_major() >= 77 else []
    r = subprocess.run([*pip, "wheel", str(src), "--no-deps", *offline, "-w", str(tmp / "wheel")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "BuildBackendWarning" not in r.stderr and "SetuptoolsDeprecationWarning" not in r.stderr, r.stderr[-3000:]
    (wheel,) = (tmp / "wheel").glob("artdeco_lite-*.whl")
    scratch = tmp / "site"
    r = subprocess.run([*pip, "install", "--no-deps", "--target", str(scratch), str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "ARTDECO_DATA_DIR", "ARTDECO_OUTPUT_DIR")}
    env.update(PYTHONPATH=str(scratch), OMP_NUM_THREADS="1")
    (tmp / "cwd").mkdir()
    return scratch, wheel, env, tmp / "cwd"


def _run(installed, *args, env=None):
    scratch, _, base_env, cwd = installed
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120, cwd=cwd,
                          env={**base_env, **(env or {})})


def test_the_wheel_ships_the_data_and_the_version(installed):
    scratch, wheel, _, _ = installed
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    shipped = {p.relative_to(ROOT).as_posix() for p in (ROOT / "data").rglob("*") if p.is_file()}
    assert {f"artdeco_lite/{n}" for n in shipped} <= names  # every data file, under artdeco_lite/data/
    assert not [n for n in names if n.startswith(("lab/", "notebooks/")) or n.endswith(".png")]  # the lab stays out
    presets = {p.relative_to(ROOT).as_posix() for p in (ROOT / "artdeco_lite" / "configs").glob("*.json")}
    assert presets and presets <= names  # the `train --config` presets
    assert f"Version: {artdeco_lite.__version__}\n" in meta and "License-Expression: MIT\n" in meta
    r = _run(installed, "-c", "import importlib.metadata as m, artdeco_lite as a, artdeco_lite.paths as p; "
                              "print(a.__file__); print(p.data_dir()); print(a.__version__, m.version('artdeco_lite'))")
    assert r.returncode == 0, r.stderr
    file, data, versions = r.stdout.splitlines()
    assert Path(file).is_relative_to(scratch) and Path(data) == scratch / "artdeco_lite" / "data"
    assert versions == f"{artdeco_lite.__version__} {artdeco_lite.__version__}"


def test_list_and_detailize_from_outside_the_checkout(installed):
    from artdeco_lite.api import list_detailizers
    from artdeco_lite.toy.shapes import make_shape

    scratch, _, env, cwd = installed
    r = subprocess.run([str(scratch / "bin" / "artdeco-lite"), "list"], capture_output=True, text=True, timeout=120,
                       cwd=cwd, env=env)  # the console script pip wrote
    assert r.returncode == 0, r.stderr
    assert [line.split()[0] for line in r.stdout.splitlines()] == list_detailizers()
    np.save(cwd / "chair.npy", make_shape("chair", 16))
    r = _run(installed, "-m", "artdeco_lite", "detailize", "chair.npy", "--detailizer", "chair_wooden",
             "--out", "chair.glb")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("wrote chair.glb:") and (cwd / "chair.glb").stat().st_size > 10_000


def test_missing_data_is_one_clear_line_naming_the_variable(installed, tmp_path):
    r = _run(installed, "-m", "artdeco_lite", "list", env={"ARTDECO_DATA_DIR": str(tmp_path / "nowhere")})
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1 and "ARTDECO_DATA_DIR" in r.stderr
