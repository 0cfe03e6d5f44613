"""Atomic file replacement for the store: see :mod:`irmap_gui.atomic`.

The recipe lives outside ``store/`` so that ``core/`` (which may not import
``store/``) writes its PNGs the same way.
"""

from irmap_gui.atomic import TEMP_SUFFIX, atomic_write, atomic_write_bytes, atomic_write_text

__all__ = ["TEMP_SUFFIX", "atomic_write", "atomic_write_bytes", "atomic_write_text"]
