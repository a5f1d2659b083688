"""Repository-wide pytest set-up: notebooks under nbval use the static pyvista backend."""

import os

os.environ.setdefault("CURVELAB_NOTEBOOK_BACKEND", "static")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")
