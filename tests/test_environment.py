"""The two dependency lists (pyproject.toml for pip, environment.yml for conda) must name the same packages."""
import re
import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
# conda-forge names that differ from PyPI names
CONDA_TO_PYPI = {"pytorch": "torch"}


def _name(req: str) -> str:
    return re.split(r"[<>=!~ \[]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _pyproject_names():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    runtime = {_name(r) for r in meta["dependencies"]}
    extras = {_name(r) for group in meta["optional-dependencies"].values() for r in group}  # dev, lab
    return runtime, extras


def _environment_names():
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    names = set()
    for dep in env["dependencies"]:
        if isinstance(dep, dict):
            names |= {_name(p) for p in dep["pip"] if not p.startswith("-e")}
        else:
            n = _name(dep)
            names.add(CONDA_TO_PYPI.get(n, n))
    return names - {"python", "pip"}, env


def test_environment_and_pyproject_name_the_same_dependencies():
    runtime, dev = _pyproject_names()
    conda, _ = _environment_names()
    assert conda == runtime | dev, (
        f"only in environment.yml: {sorted(conda - runtime - dev)}; "
        f"only in pyproject.toml: {sorted((runtime | dev) - conda)}")


def test_environment_installs_the_package_itself_and_python_311():
    _, env = _environment_names()
    pip_entries = [d for d in env["dependencies"] if isinstance(d, dict)][0]["pip"]
    assert "-e ." in pip_entries
    assert "python=3.11" in env["dependencies"]
    assert "conda-forge" in env["channels"]


def test_torch_requirement_is_a_range_that_the_cpu_wheel_satisfies():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    torch_req = [r for r in meta["dependencies"] if _name(r) == "torch"]
    assert torch_req == ["torch>=2.2"], torch_req
    assert "torch==2.13.0" in (ROOT / "Makefile").read_text()


def test_make_installs_the_lab_extra_and_sets_the_backend_explicitly():
    """`make setup` installs the lab extra (the browser test needs it too); `make lab` defaults to the interactive
    html backend, while tests, nbval and stored notebooks run with the static one (PNG outputs)."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "lab" in meta["optional-dependencies"]
    make = (ROOT / "Makefile").read_text()
    assert "-e '.[dev,lab]'" in make
    lab = make.split("\nlab:", 1)[1].split("\n\n", 1)[0]
    assert "ARTDECO_PYVISTA_BACKEND:-html" in lab
    for target in ("test", "test-fast", "notebooks"):
        recipe = make.split(f"\n{target}:", 1)[1].split("\n\n", 1)[0]
        assert "$(STATIC)" in recipe, f"make {target} must run with the static backend"
    assert "STATIC := ARTDECO_PYVISTA_BACKEND=static" in make


def test_ci_runs_the_readme_test_command_and_the_lab_stays_out_of_it():
    """.ci/run is exactly the README's `make test`; the lab's tests run only under `make lab-test`."""
    assert "\nmake test\n" in (ROOT / ".ci" / "run").read_text()
    quickstart = (ROOT / "README.md").read_text().split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    assert "\nmake demo " in quickstart and "\nmake test " in quickstart
    make = (ROOT / "Makefile").read_text()
    test = make.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    assert "pytest tests --nbval-lax notebooks" in test and "lab" not in test
    lab_test = make.split("\nlab-test:", 1)[1].split("\n\n", 1)[0]
    assert "pytest lab/tests" in lab_test
    assert (ROOT / "lab" / "LOG.md").is_file() and list((ROOT / "lab" / "tests").glob("test_*.py"))
