# Conda alternative to `make setup` (conda-forge, CPU). The Makefile/pip route is the tested one.
#   conda env create -f environment.yml && conda activate artdeco-lite
name: artdeco-lite
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  # runtime (same names as [project.dependencies] in pyproject.toml)
  - pytorch>=2.2
  - numpy>=1.24
  - matplotlib>=3.7
  - ipywidgets>=8.0
  - pyvista>=0.43
  - trimesh>=4.0
  - scikit-image>=0.21
  - tqdm>=4.60
  # dev (same names as [project.optional-dependencies].dev)
  - pytest>=7.4
  - nbval>=0.11
  - jupyterlab>=4.0
  - ipykernel>=6.0
  - nbformat>=5.9
  - nbconvert>=7.0
  - pyyaml>=6.0
  # lab (same names as [project.optional-dependencies].lab): interactive pyvista views in JupyterLab
  - pip:
      - playwright>=1.40
      - trame-pyvista[jupyter]>=0.3
      - -e .
