"""Sessions for the pipeline: save the run as an ``.irmap``, open one again.

:class:`SessionFiles` is a part of :class:`~irmap_gui.pipeline.pipeline.Pipeline`
(as :class:`~irmap_gui.pipeline.live.LiveLink` and
:class:`~irmap_gui.pipeline.loop_job.LoopClosing` are). A session opens as a
replay of its raw log with its settings, at its scan. A session whose log
cannot make the map again (empty, no record, not an irlog:
:func:`~irmap_gui.store.session.log_warning`) opens with that warning in a
``message_logged`` event and its map as saved: nothing is re-mapped, which
would replace the map by an empty one.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from irmap_gui.atomic import atomic_write_bytes


class SessionFiles:
    """The session half of the pipeline (state set up in ``Pipeline.__init__``)."""

    def _log_path(self) -> Path | None:
        if self._recorder is not None:
            return self._recorder.path
        path = getattr(self._source, "path", None)
        if path is not None:
            return Path(path)
        return self._last_recording

    @property
    def stored_map_only(self) -> bool:
        """The map shown is a session's as saved, with no log behind it to re-make it."""
        return getattr(self, "_stored_map", False)

    def save_session(self, path, calibration=None) -> None:
        """Save the map, its log and settings as an ``.irmap`` session.

        ``calibration`` is a Calibration, the path of its file, or None.
        """
        from irmap_gui.store.session import save_session, session_from_run

        log = self._log_path()
        if log is None or not Path(log).exists():
            self._emit("error_occurred", "nothing to save: the map has no log behind it "
                                         "(record while connected, or open a log)")
            return
        try:
            cal = calibration if not isinstance(calibration, (str, os.PathLike)) else None
            if isinstance(calibration, (str, os.PathLike)) and str(calibration):
                from irmap_gui.core.calibration import Calibration

                cal = Calibration.load(calibration)
            # with a pose stage on, the session keeps both: the odometry and the poses the map is made at
            stage = self._cm.pose_stage
            corrected = stage is not None and stage.active
            as_irlog = getattr(self._source, "irlog_bytes", None)  # a CARMEN log, bag, MCAP file
            session = session_from_run(as_irlog() if as_irlog else Path(log), self._cm.mapper,
                                       self.odometry_trajectory() if corrected else self.trajectory(),
                                       corrected_trajectory=self.trajectory() if corrected else None,
                                       settings=self._settings, calibration=cal,
                                       scan_index=self._cm.position)
            # between 1 MB chunks: a frame being drawn meanwhile goes first
            out = save_session(Path(path), session, progress=lambda *_: self.display_gate.wait())
        except Exception as exc:  # the store's messages name the file and the member
            self._emit("error_occurred", f"could not save the session {path}: {exc}")
            return
        self._emit("session_saved", str(out))

    def open_session(self, path) -> None:
        """Open an ``.irmap`` session: its log replayed with its settings, at its scan.

        A session whose log cannot re-make its map opens with its map as
        saved and a warning (see the module docstring).
        """
        from irmap_gui.core.mapper import MapperSettings
        from irmap_gui.store.session import calibration_from_dict, load_session, log_warning

        path = Path(path)
        try:
            session = load_session(path)
            settings = MapperSettings.from_dict(session.settings) if session.settings else MapperSettings()
            cal = calibration_from_dict(session.calibration, path) if session.calibration else None
            warning = log_warning(session, path)
            log_path = self._recordings_dir / f"{path.stem}.session.irlog"
            if warning is None:
                log_path.parent.mkdir(parents=True, exist_ok=True)
                if not log_path.exists() or log_path.read_bytes() != session.log_bytes:
                    atomic_write_bytes(log_path, session.log_bytes)  # never a half-copied log
        except Exception as exc:
            self._emit("error_occurred", f"could not open the session {path}: {exc}")
            return
        self._settings = settings
        if cal is not None:
            self._corrector = cal.corrector
            self._spec = cal.apply_to(self._spec)
        info = {"path": str(path), "settings": settings, "calibration": cal,
                "scan_index": int(session.scan_index), "warning": warning}
        if warning is not None:
            self._emit("message_logged", "warning", warning)
            if self._show_stored_map(session, path):
                self._emit("session_loaded", info)
            return
        self.open_log(log_path, sensor_defaults=False)
        if self._mode != "replay":
            return
        self._target = min(int(session.scan_index), len(self._source))
        self._job = ("seek", self._target)
        self._emit("session_loaded", info)

    def _show_stored_map(self, session, path) -> bool:
        """The session's map as saved, with nothing to replay (its log cannot re-make it)."""
        self._close_link("opened a session", user=True)
        self._stop_recording()
        self._new_source(None)
        self._mode = "idle"
        self._playing = False
        from irmap_gui.core.grid import OccupancyGrid

        try:
            # the saved grid as it is: nothing will be mapped into it, so it need
            # not lie on the lattice of the settings' origin
            g = OccupancyGrid(session.shape, session.cell_cm, session.x0_cm, session.y0_cm)
        except ValueError as exc:
            self._emit("error_occurred", f"could not show the map of the session {path}: {exc}")
            return False
        g.log_odds = np.array(session.log_odds, dtype=np.float64)
        g.counts = np.array(session.counts, dtype=np.uint32)
        mapper = self._cm.mapper
        mapper.grid = g
        mapper.grid_generation = getattr(mapper, "grid_generation", 0) + 1
        self._stored_map = True  # cleared by the next source
        self._grid_sig = None
        self._dirty_full = True
        self._publish(force=True)
        return True
