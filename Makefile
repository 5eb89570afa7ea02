# artdeco-lite: two commands for a fresh machine (Python 3.11 + pip + git).
#   make demo   set up .venv (if missing) and run the main job  -> outputs/demo/
#   make test   set up .venv (if missing) and run tests + notebooks (nbval)
#   make lab    open JupyterLab on notebooks/ with interactive (rotatable) pyvista views
#   make lab-test  the investigation scripts' tests in lab/tests (not part of make test; see lab/LOG.md)
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
# torch is pinned to the CPU wheel this machine kind ships on local disk; the package itself asks for a range.
TORCH_PIN ?= torch==2.13.0

# Headless plotting: VTK falls back to EGL (Mesa) when no display exists.
ifeq ($(DISPLAY),)
export VTK_DEFAULT_OPENGL_WINDOW := vtkEGLRenderWindow
export PYVISTA_OFF_SCREEN := true
endif

# pyvista's notebook backend, ONE setting (artdeco_lite.ui.viz.set_backend): `make lab` defaults to "html"
# (vtk.js views you turn with the mouse; override with `make lab ARTDECO_PYVISTA_BACKEND=static|trame`);
# tests, nbval and stored notebooks always use "static" (PNGs that GitHub and nbviewer show).
STATIC := ARTDECO_PYVISTA_BACKEND=static

.PHONY: setup demo test test-fast lab lab-test notebooks benchmarks clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH_PIN)"
	$(PY) -m pip install --quiet -e '.[dev,lab]'
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(PY) -m artdeco_lite demo

test: setup
	@bash scripts/install_chromium.sh
	$(STATIC) $(PY) -m pytest tests --nbval-lax notebooks

test-fast: setup
	$(STATIC) $(PY) -m pytest tests

lab: setup
	ARTDECO_PYVISTA_BACKEND=$${ARTDECO_PYVISTA_BACKEND:-html} $(VENV)/bin/jupyter lab notebooks/

# The lab (lab/: one-off investigation scripts, their tests, the failure gallery) is outside the wheel and make test.
lab-test: setup
	$(STATIC) $(PY) -m pytest lab/tests

# Re-execute every notebook and the answer keys in place (stores outputs for readers; student versions stay output-free).
notebooks: setup
	for nb in notebooks/*.ipynb notebooks/answers/*.ipynb; do $(STATIC) $(VENV)/bin/jupyter nbconvert --to notebook --execute --inplace "$$nb" || exit 1; done

benchmarks: setup
	for b in benchmarks/*.py; do $(PY) "$$b" || exit 1; done

clean:
	rm -rf outputs .pytest_cache
