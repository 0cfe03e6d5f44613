"""pyqtgraph, configured once for irmap.

Import pyqtgraph through this module (``from irmap_gui.ui.pg_setup import pg``)
so that every view gets the same configuration:

- the Qt binding is PySide6: pyqtgraph picks its binding from the environment
  variable ``PYQTGRAPH_QT_LIB`` or from whichever binding was imported first,
  and a stray PyQt in the environment must not win;
- images are numpy (row, col) arrays: ``imageAxisOrder='row-major'``, so a
  grid's row 0 is the first image row (the views still place it at the top by
  their transform, see :mod:`irmap_gui.ui.map_view`).
"""

from __future__ import annotations

import os
import sys

BINDING = "PySide6"

if "pyqtgraph" not in sys.modules:
    os.environ["PYQTGRAPH_QT_LIB"] = BINDING

import PySide6  # noqa: E402,F401  (imported first so pyqtgraph finds it loaded)
import pyqtgraph as pg  # noqa: E402
from pyqtgraph.Qt import QT_LIB  # noqa: E402

if QT_LIB != BINDING:  # pragma: no cover - only with a foreign binding preloaded
    raise ImportError(
        f"pyqtgraph is using the {QT_LIB} binding, irmap needs {BINDING}: "
        f"import irmap_gui.ui.pg_setup before pyqtgraph, or set PYQTGRAPH_QT_LIB={BINDING}"
    )

pg.setConfigOptions(imageAxisOrder="row-major")

__all__ = ["pg", "BINDING"]
