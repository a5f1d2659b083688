"""curvelab: support-free multi-axis 3D printing with RBF-weighted curved layers.

Pipeline (one module per stage, see ``../shared/DESIGN.md``)::

    io / tetmesh  ->  field  ->  rbf  ->  layers  ->  metrics  ->  optimize
                                                  ->  toolpath -> collision -> machine

The core imports only numpy/scipy-level libraries; ``curvelab.viz`` holds everything that draws.
"""

from curvelab.errors import CurvelabError, InputError

__version__ = "0.1.0"
__all__ = ["CurvelabError", "InputError", "__version__"]
