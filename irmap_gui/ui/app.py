"""``irmap-gui``: the desktop application.

    irmap-gui [--demo] [--replay LOG] [--screenshot PATH --quit-after SECONDS] [--size WxH]

``--demo`` starts connected to the virtual robot in the paper's lecture room,
streaming in real time. ``--replay LOG`` opens a log and plays it.
``--screenshot PATH --quit-after S`` saves the window as a PNG after S seconds
and exits (works with ``QT_QPA_PLATFORM=offscreen``). With ``--quit-after``
the last line of stdout is a JSON status for scripts (``ui/script_status.py``);
everything else goes to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from irmap_gui import __version__


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size wants WIDTHxHEIGHT, e.g. 1280x800, not {text!r}") from None
    if not (320 <= w <= 10000 and 240 <= h <= 10000):
        raise argparse.ArgumentTypeError(f"--size {text}: width and height must be 320..10000 and 240..10000")
    return w, h


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--quit-after wants seconds, not {text!r}") from None
    if not (0.0 <= v <= 86400.0):
        raise argparse.ArgumentTypeError(f"--quit-after {text}: must be 0..86400 seconds")
    return v


def build_parser() -> argparse.ArgumentParser:
    from irmap_gui.core.settings import POSES

    p = argparse.ArgumentParser(
        prog="irmap-gui",
        description="Occupancy-grid mapping with an infrared range-finder scanner: the desktop app.")
    p.add_argument("--version", action="version", version=f"irmap-gui {__version__}")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--demo", action="store_true",
                   help="connect to the virtual robot in the paper's lecture room, streaming in real time")
    g.add_argument("--replay", metavar="LOG", type=Path, help="open a recorded .irlog and play it")
    p.add_argument("--speed", default="1", metavar="X",
                   help="replay speed for --replay: 0.25 … 16, or 'max' (default 1)")
    p.add_argument("--pose", choices=POSES, metavar="|".join(POSES),
                   help="where each scan's pose comes from, as the Mapper settings' Pose (and remembered "
                        "there): odometry, scan-to-map matching, or matching and loop closure (slam); "
                        "auto = odometry when the source has it, else match")
    p.add_argument("--screenshot", metavar="PATH", type=Path,
                   help="save the window as a PNG after --quit-after seconds, then exit")
    p.add_argument("--quit-after", metavar="SECONDS", type=_seconds,
                   help="exit after this many seconds")
    p.add_argument("--size", metavar="WxH", type=_size, help="window size, e.g. 1280x800")
    return p


def _parse_speed(text: str):
    if text.lower() in ("max", "fast", "inf"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise SystemExit(f"irmap-gui: error: --speed wants 0.25 … 16 or 'max', not {text!r}")
    if not (0.25 <= v <= 16.0):
        raise SystemExit(f"irmap-gui: error: --speed {text}: must be 0.25 … 16 or 'max'")
    return v


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    args = build_parser().parse_args(argv)
    if args.quit_after is None:
        return _main(args, t_start, None)
    from irmap_gui.ui.script_status import stdout_kept_for_status
    with stdout_kept_for_status() as print_status:
        return _main(args, t_start, print_status)


def _main(args, t_start: float, print_status) -> int:
    if args.screenshot is not None and args.quit_after is None:
        print("irmap-gui: error: --screenshot needs --quit-after SECONDS", file=sys.stderr)
        return 2
    if args.replay is not None and not args.replay.is_file():
        print(f"irmap-gui: error: --replay {args.replay}: no such file", file=sys.stderr)
        return 2
    speed = _parse_speed(args.speed)

    from irmap_gui.ui.platform_check import EXIT_NO_PLATFORM, check_platform
    problem = check_platform()  # before Qt: its failure to open a window is an abort
    if problem:
        print(problem, file=sys.stderr)
        return EXIT_NO_PLATFORM

    from PySide6.QtCore import QTimer
    from PySide6.QtGui import QIcon
    from PySide6.QtWidgets import QApplication

    from irmap_gui.ui.process import setup_process

    app = QApplication.instance() or QApplication(sys.argv[:1])
    setup_process(freeze_program=True)  # gc, switch interval, pyqtgraph, SDK logging: before any window
    app.setApplicationName("irmap-gui")
    app.setOrganizationName("irmap")
    app.setApplicationVersion(__version__)
    app.setWindowIcon(QIcon.fromTheme("applications-science"))

    from irmap_gui.core import numpy_fallback
    from irmap_gui.ui.main_window import MainWindow

    # until the compiled kernels are ready (built in the background, or loaded
    # from numba's cache), the mappers use the plain ones: nothing waits
    numpy_fallback.use_until_compiled()
    window = MainWindow(check_recovery=args.screenshot is None and args.quit_after is None)
    if args.size:
        window.resize(*args.size)
    script_status = None
    if print_status is not None:
        from irmap_gui.ui.script_status import ScriptStatus
        script_status = ScriptStatus(window)
    window.show()
    t_visible = time.perf_counter() - t_start
    if script_status is not None:
        script_status.window_shown()
    if os.environ.get("IRMAP_GUI_TIMING"):
        print(f"irmap-gui: window visible after {t_visible:.2f} s", file=sys.stderr)

    # the kernels compile in the background while the plain ones map
    window.start_mapper_warmup()
    if args.pose is not None:
        window.settings_panel.set_pose(args.pose)
    if args.demo:
        window.connect_demo("lecture_room")
        window.map_view.set_follow(False)
    elif args.replay is not None:
        window.open_log(args.replay)
        window.replay_controls.set_speed(speed)
        window.commands.play.emit(True)

    status = {"code": 0}
    if args.quit_after is not None:
        def finish():
            if args.screenshot is not None:
                window._tick()  # the newest map, even if the timer has not come round
                app.processEvents()
                pix = window.grab()
                args.screenshot.parent.mkdir(parents=True, exist_ok=True)
                if not pix.save(str(args.screenshot), "PNG"):
                    print(f"irmap-gui: error: could not write {args.screenshot}", file=sys.stderr)
                    status["code"] = 1
                else:
                    print(f"irmap-gui: saved {args.screenshot} ({pix.width()}x{pix.height()})",
                          file=sys.stderr)
            status["line"] = script_status.line()  # counted up to now, not the shutdown
            print_status(status["line"])
            window.shutdown()
            window.close()
            app.quit()

        QTimer.singleShot(int(args.quit_after * 1000), finish)
    rc = app.exec()
    if print_status is not None and "line" not in status:  # the window was closed first
        print_status(script_status.line())
    window.shutdown()  # at once if finish() did it: then this asks the thread itself
    if window.worker_thread.isRunning():
        # the mapping thread did not stop in time: Qt aborts when a running
        # QThread is destroyed, so leave without tearing the objects down
        print("irmap-gui: the mapping thread did not stop; leaving without waiting for it",
              file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status["code"] or int(rc) or 1)
    return status["code"] or int(rc)


if __name__ == "__main__":
    sys.exit(main())
