"""The folders curvelab writes and reads: one module per folder kind.

- :mod:`curvelab.folders.run` — a slice run (``curvelab slice``/``optimize``/``plan``): the mesh,
  the field, the layers, ``summary.json``;
- :mod:`curvelab.folders.toolpath` — a toolpath (``curvelab toolpath``): points, nozzle
  vectors, extrusion, collision and overhang reports;
- :mod:`curvelab.folders.plan` — a UR5 plan (``curvelab robot plan``): the sampled trajectory,
  the controller program, the report.

Each summary carries ``{"kind": ..., "format": N}`` so a reader can refuse a folder of another
kind or a newer format with a clear message. Reading a folder never imports the CLI or viz.
"""
