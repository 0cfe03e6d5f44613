"""``irmap`` builds its command line without the slow imports the commands use later."""

import subprocess
import sys

# Each costs 0.1-0.2 s at start-up; the commands import them when they run.
HEAVY = ("scipy", "numba", "matplotlib", "PySide6", "pyqtgraph")


def test_building_the_command_line_imports_nothing_heavy():
    code = (
        "import sys\n"
        "from irmap_gui.cli import build_parser\n"
        "build_parser()\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported by `irmap --help`: {out.stdout.strip()}"


def test_the_settings_import_no_numba():
    """The settings and their names are what commands and panels offer before
    anything is mapped: they must not pay for the kernel's compiler."""
    code = (
        "import sys\n"
        "import irmap_gui.core.settings\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported by irmap_gui.core.settings: {out.stdout.strip()}"


def test_the_main_window_imports_no_numba_before_it_shows():
    """The window shows before any numba import (about 1-3 s of a start): its
    modules, and a mapper built while the plain kernels stand in, import none."""
    code = (
        "import os, sys\n"
        "os.environ.setdefault('QT_QPA_PLATFORM', 'offscreen')\n"
        "import irmap_gui.ui.main_window\n"
        "from irmap_gui.core import numpy_fallback\n"
        "from irmap_gui.core.mapper import Mapper\n"
        "numpy_fallback.use_until_compiled()\n"
        "from irmap_gui.core.spec import PB9_01\n"
        "m = Mapper(spec=PB9_01)\n"
        "m.step((0.0, 0.0, 0.0), [100.0] * m.n_beams)\n"
        "assert m.stats.scans == 1\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')\n"
        "                      or m.startswith('irmap_gui.core.kernels'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported before the window shows: {out.stdout.strip()}"
