# conda users: `conda env create -f environment.yml && conda activate curvelab`
# Mirrors pyproject.toml (core + viz + robot + dask + dev); pip is used where conda-forge lags.
name: curvelab
channels:
  - conda-forge
dependencies:
  - python=3.11
  - numpy>=1.26
  - scipy>=1.11
  - meshio>=5.3
  - tqdm>=4.66
  - pyvista>=0.43
  - matplotlib>=3.8
  - ipywidgets>=8.1
  - imageio>=2.31
  - trame>=3.5
  - trame-vtk>=2.8
  - trame-vuetify>=2.4
  - dask>=2024.1
  - distributed>=2024.1
  - pytest>=8
  - hypothesis>=6.100
  - ruff>=0.4
  - nbval>=0.11
  - nbformat>=5.9
  - jupyterlab>=4.1
  - pip
  - pip:
      - libigl>=2.5
      - tetgen>=0.6.4
      - pymeshlab>=2023.12
      - pymoo>=0.6.1
      - ur-rtde>=1.5
      - trame-pyvista>=0.3
      - anywidget>=0.9
      - cholespy>=2.2.0
      - pyamg>=5.4.1
      - pytetwild>=0.4
      - -e .
