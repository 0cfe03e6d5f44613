"""irmap: occupancy-grid mapping with a low-cost infrared range-finder scanner.

The package is split in two layers: everything under ``irmap_gui.core``,
``irmap_gui.device``, ``irmap_gui.store`` and ``irmap_gui.commands`` is
Qt-free; only ``irmap_gui.ui`` imports PySide6 / pyqtgraph.
"""

__version__ = "0.1.0"
