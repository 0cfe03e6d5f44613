"""``irmap-gui --demo`` on a real X server (Xvfb), as the Quick start runs it.

The other GUI tests use Qt's offscreen platform, which needs none of the
system libraries of the X11 (xcb) plugin: this one is what notices a missing
one. The X server is pytest-xvfb's (``xvfb`` fixture: one Xvfb for the
session, its ``DISPLAY`` set for every test; ``--no-xvfb`` turns it off). Where
``CI`` is set, not being able to run it is a failure, not a skip.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from irmap_gui.ui import platform_check


def _cannot_run(reason: str):
    if os.environ.get("CI"):
        pytest.fail(f"CI must run the real-display test: {reason}")
    pytest.skip(reason)


@pytest.fixture
def x_display(xvfb):
    """pytest-xvfb's X server; its name (":N")."""
    if xvfb is None:
        _cannot_run("no Xvfb for the session: pytest-xvfb is off (--no-xvfb) or Xvfb is not "
                    "installed (apt-get install xvfb)")
    return f":{xvfb.display}"


def test_the_other_tests_stay_on_the_offscreen_platform(qapp):
    """pytest-xvfb sets DISPLAY for the whole session; the conftest's choice of
    Qt's offscreen platform still holds for every test in this process."""
    if os.environ.get("QT_QPA_PLATFORM", "offscreen") != "offscreen":
        pytest.skip(f"QT_QPA_PLATFORM={os.environ['QT_QPA_PLATFORM']} chosen by hand")
    assert qapp.platformName() == "offscreen"


def _irmap_gui() -> list[str]:
    script = Path(sys.executable).with_name("irmap-gui")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "irmap_gui.ui.app"]


@pytest.mark.slow
def test_the_demo_maps_scans_on_a_real_x_server(x_display, tmp_path):
    missing = platform_check.missing_libraries()
    if missing:
        _cannot_run(f"Qt's xcb plugin lacks {', '.join(missing)}: "
                    f"{platform_check.install_hint(missing)}")
    env = {k: v for k, v in os.environ.items()
           if k not in ("QT_QPA_PLATFORM", "WAYLAND_DISPLAY", "XDG_SESSION_TYPE")}
    env.update(DISPLAY=x_display, IRMAP_NO_USER_SETTINGS="1",
               IRMAP_RECORDINGS_DIR=str(tmp_path / "recordings"))
    png = tmp_path / "demo.png"
    # the plain kernels map while the compiled ones are built: a few seconds suffice
    proc = subprocess.run(_irmap_gui() + ["--demo", "--quit-after", "12", "--screenshot", str(png),
                                          "--size", "1024x700"],
                          env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    status = json.loads(proc.stdout.splitlines()[-1])
    assert status["scans_mapped"] > 0, status
    assert status["frames_drawn"] > 0 and status["first_map_s"] is not None, status
    assert png.stat().st_size > 10_000
