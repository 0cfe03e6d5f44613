"""What decides a map: :class:`MapperSettings` and the names of the mappings
and corrections, in one module that imports no numba.

Everything that offers, stores or checks settings (the command line, the
settings panel, sessions, the report) imports the names from here, so the
choices cannot drift apart and building a command line stays fast. The
mapper itself is in :mod:`irmap_gui.core.mapper`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from irmap_gui.core.spec import MountPose


def logit(p: float) -> float:
    """``log(p / (1 - p))``."""
    return math.log(p / (1.0 - p))


#: OctoMap's defaults: hit 0.7, miss 0.4, clamping 0.12 / 0.97.
OCTOMAP_HIT = 0.7
OCTOMAP_MISS = 0.4
OCTOMAP_CLAMP = (0.12, 0.97)

#: The mappings, with the label a user sees (``MapperSettings.mapping``).
MAPPING_LABELS = {
    "bayes": "Bayesian (paper, eqs. 8–12)",
    "direct": "Direct (no probabilities, Fig. 10)",
    "inverse": "Fixed inverse model (OctoMap)",
}
#: The corrections, with their labels (``MapperSettings.correction``).
CORRECTION_LABELS = {"nn": "NN corrector (eq. 2)", "raw": "Raw readings"}
MAPPINGS = tuple(MAPPING_LABELS)
CORRECTIONS = tuple(CORRECTION_LABELS)
#: The report's order: from the simplest mapping to the paper's.
MAPPINGS_SIMPLEST_FIRST = ("direct", "inverse", "bayes")
NO_RETURN_RULES = ("pass", "skip")
#: Where each scan's pose comes from, with labels (``MapperSettings.pose``).
POSE_LABELS = {
    "auto": "Automatic (odometry when the source has it, else matching)",
    "odometry": "Odometry as recorded (the paper)",
    "match": "Scan-to-map matching",
    "slam": "Matching and loop closure",
}
POSES = tuple(POSE_LABELS)


class SettingsError(ValueError):
    """Mapper settings that cannot be used; ``field`` names the bad field
    (None when the whole value is wrong)."""

    def __init__(self, field_name: str | None, message: str):
        super().__init__(message)
        self.field = field_name


@dataclass(frozen=True)
class MapperSettings:
    """Everything that decides the map, validated by :meth:`validate`.

    Attributes
    ----------
    cell_cm : float
        Cell side (cm); Table II: 5.
    size_cm : float
        Initial extent of the global grid on each side (cm), measured between
        the outermost cell centres: ``ceil(size_cm / cell_cm) + 1`` cells
        (1750 cm -> 351 at 5 cm, Table II). The grid grows when scans reach
        past it.
    origin_cm : (float, float)
        World position (x, y) of the centre of cell (0, 0); the grid extends
        towards +x and -y from it.
    alpha : float
        Eq. 10's weight in [0, 1): the chance of a false stop at an empty cell
        relative to a detection. The paper does not give it.
    r_max_cm : float
        R_max of eq. 9 (cm): cells at or beyond it are never updated, and a
        corrected reading at or beyond it is a no return.
    clamp_logodds : (float, float)
        (low, high) bounds of every cell's log-odds, low < 0 < high. Default:
        OctoMap's 0.12 / 0.97 in log-odds.
    mapping : {"bayes", "direct", "inverse"}
        ``bayes``: the paper's eqs. 7-12. ``direct``: the paper's Fig. 10,
        readings written straight into the grid: the cell containing each
        return's end point is set to the high clamp and stays there (every
        corrected reading is plotted, none is weighed against another), and
        the cells the beam crossed before it are set to the low clamp unless a
        reading has marked them; no-return beams change nothing. ``inverse``:
        the fixed hit/miss inverse model (OctoMap): the end-point cell adds
        ``logit(inverse_hit)``, every cell crossed before it
        ``logit(inverse_miss)``, once per cell per scan, hit over miss.
    correction : {"nn", "raw"}
        ``nn``: readings go through the corrector (eq. 2) first; ``raw``: as read.
    mount : MountPose or None
        Sensor pose on the robot; None takes the sensor spec's.
    pose : {"auto", "odometry", "match", "slam"}
        Where each scan's pose comes from. ``odometry``: as recorded, taken as
        exact (the paper). ``match``: corrected by scan-to-map matching with
        the odometry as prior (``core/pose``, ``docs/pose.md``). ``slam``:
        matching plus loop closure over a pose graph, then a re-map.
        ``auto`` (default): ``odometry`` where the source has odometry,
        ``match`` where it has none. The mapper itself maps the poses it is
        given; the pipeline applies this choice.
    no_return : {"pass", "skip"}
        ``skip`` (default): a beam with no return (or a corrected reading >=
        R_max) changes nothing (counted): on the PB9-01 a lost beam cannot be
        told apart from a specular loss at a glossy surface, and taking it as
        free space clears such surfaces (docs/mapping.md). ``pass``: such a
        beam is evidence that it passed every cell up to R_max (sensor model's
        ratio ``(1 - pdet) / (1 - pfal)``; misses in ``inverse``).
    inverse_hit, inverse_miss : float
        Probabilities of the ``inverse`` model (OctoMap: 0.7, 0.4).
    max_size_cm : float
        Largest extent the grid may grow to on either side (cm); a scan that
        would need more is skipped (counted), so an absurd pose cannot
        exhaust memory.
    extent_sigma : float
        ``bayes`` only: a return's beam updates the cells up to
        ``z + extent_sigma * sigma(z)`` (below R_max), i.e. how far behind
        the reading eq. 12 is applied; in [0, 4] (0: no cell beyond the one
        that contains the reading). Default 2 (measured on
        every bundled world: docs/mapping.md, "How far behind the reading").
        Sessions saved without it load with 2.
    bayes_clamp_high : float or None
        ``bayes`` only: the upper bound of a cell's log-odds, in place of
        ``clamp_logodds``' high one (which ``direct`` and ``inverse`` keep);
        None takes ``clamp_logodds``' high one. Default 50: in practice no
        upper bound, as in the paper's eq. 7 (measured on every bundled
        world: docs/mapping.md, "The clamp"). Sessions saved without it load
        with None, the map they were saved with.
    deskew : bool
        Map each beam from the sensor's pose at its own moment of the sweep:
        the motion between the previous mapped scan's pose and this one's,
        at constant velocity, spread over the sensor's sweep
        (``SensorSpec.sweep_s``, beam 0 first, the time stamp at the sweep's
        end), so that a scan taken while turning or driving is mapped
        unbent. Default on (measured on every bundled world: docs/mapping.md,
        "Deskew"). Off: every beam from the pose at the scan's time stamp,
        as in the paper. Sessions saved without it load with it off, the map
        they were saved with.
    """

    cell_cm: float = 5.0
    size_cm: float = 1750.0
    origin_cm: tuple[float, float] = (0.0, 0.0)
    alpha: float = 0.1
    r_max_cm: float = 300.0
    clamp_logodds: tuple[float, float] = field(
        default=(logit(OCTOMAP_CLAMP[0]), logit(OCTOMAP_CLAMP[1])))
    mapping: str = "bayes"
    correction: str = "nn"
    mount: MountPose | None = None
    no_return: str = "skip"
    pose: str = "auto"
    inverse_hit: float = OCTOMAP_HIT
    inverse_miss: float = OCTOMAP_MISS
    max_size_cm: float = 20000.0
    extent_sigma: float = 2.0
    bayes_clamp_high: float | None = 50.0
    deskew: bool = True

    # -- derived -------------------------------------------------------------
    @property
    def grid_cells(self) -> int:
        """Cells per side of the initial grid."""
        return int(math.ceil(self.size_cm / self.cell_cm - 1e-9)) + 1

    @property
    def window_half(self) -> int:
        """Half-size (cells) of the local map: every cell whose centre lies
        closer than R_max to a sensor anywhere in the centre cell is inside."""
        return int(math.ceil(self.r_max_cm / self.cell_cm + 0.5)) - 1

    @property
    def window_cells(self) -> int:
        """Cells per side of the local map (121 at the defaults)."""
        return 2 * self.window_half + 1

    @property
    def clamp_for_mapping(self) -> tuple[float, float]:
        """(low, high) log-odds bounds the chosen mapping clamps each cell to."""
        lo, hi = (float(v) for v in self.clamp_logodds)
        if self.mapping == "bayes" and self.bayes_clamp_high is not None:
            hi = float(self.bayes_clamp_high)
        return lo, hi

    def validate(self) -> "MapperSettings":
        """Check every field; raise :class:`SettingsError` naming the first bad one."""

        def num(name, lo=None, hi=None, lo_open=False, hi_open=False):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise SettingsError(name, f"MapperSettings.{name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise SettingsError(name, f"MapperSettings.{name} must be finite, got {v!r}")
            if lo is not None and (v < lo or (lo_open and v == lo)):
                raise SettingsError(name, f"MapperSettings.{name} = {v:g} is below its range "
                                 f"{'(' if lo_open else '['}{lo:g}, {'∞' if hi is None else f'{hi:g}'}"
                                 f"{')' if hi_open or hi is None else ']'}")
            if hi is not None and (v > hi or (hi_open and v == hi)):
                raise SettingsError(name, f"MapperSettings.{name} = {v:g} is above its range "
                                 f"{'(' if lo_open else '['}{'-∞' if lo is None else f'{lo:g}'}, {hi:g}"
                                 f"{')' if hi_open else ']'}")
            return v

        cell = num("cell_cm", 0.1, 100.0)
        num("r_max_cm", 1.0, 10000.0)
        num("alpha", 0.0, 1.0, hi_open=True)
        num("extent_sigma", 0.0, 4.0)
        size = num("size_cm", 0.0)
        if size < cell:
            raise SettingsError("size_cm", f"MapperSettings.size_cm = {size:g} is smaller than one cell ({cell:g} cm)")
        max_size = num("max_size_cm", 0.0)
        if max_size < size:
            raise SettingsError("max_size_cm", f"MapperSettings.max_size_cm = {max_size:g} is smaller than size_cm = {size:g}")
        if max_size / cell > 20000:
            raise SettingsError("max_size_cm", f"MapperSettings.max_size_cm = {max_size:g} allows {max_size / cell:.0f} "
                             "cells per side; at most 20000")
        if self.r_max_cm / cell > 600:
            # the local map is (2 R_max / cell + 1)^2 cells of scratch
            raise SettingsError("r_max_cm", f"MapperSettings.r_max_cm / cell_cm = {self.r_max_cm / cell:.0f} cells: "
                             "the local map would be too large (at most 600 cells of reach)")
        try:
            ox, oy = (float(v) for v in self.origin_cm)
        except (TypeError, ValueError):
            raise SettingsError("origin_cm", f"MapperSettings.origin_cm must be (x, y) in cm, got {self.origin_cm!r}") from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise SettingsError("origin_cm", f"MapperSettings.origin_cm must be finite, got {self.origin_cm!r}")
        try:
            lo, hi = (float(v) for v in self.clamp_logodds)
        except (TypeError, ValueError):
            raise SettingsError("clamp_logodds", "MapperSettings.clamp_logodds must be (low, high) log-odds, "
                             f"got {self.clamp_logodds!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and -50.0 <= lo < 0.0 < hi <= 50.0):
            raise SettingsError("clamp_logodds", "MapperSettings.clamp_logodds must satisfy -50 <= low < 0 < high <= 50, "
                             f"got {self.clamp_logodds!r}")
        if self.bayes_clamp_high is not None:
            num("bayes_clamp_high", 0.0, 50.0, lo_open=True)
        if not isinstance(self.deskew, bool):
            raise SettingsError("deskew", f"MapperSettings.deskew must be true or false, got {self.deskew!r}")
        if self.mapping not in MAPPINGS:
            raise SettingsError("mapping", f"MapperSettings.mapping must be one of {', '.join(MAPPINGS)}; got {self.mapping!r}")
        if self.correction not in CORRECTIONS:
            raise SettingsError("correction", f"MapperSettings.correction must be one of {', '.join(CORRECTIONS)}; "
                             f"got {self.correction!r}")
        if self.no_return not in NO_RETURN_RULES:
            raise SettingsError("no_return", f"MapperSettings.no_return must be one of {', '.join(NO_RETURN_RULES)}; "
                             f"got {self.no_return!r}")
        if self.pose not in POSES:
            raise SettingsError("pose", f"MapperSettings.pose must be one of {', '.join(POSES)}; got {self.pose!r}")
        hit = num("inverse_hit", 0.5, 1.0, lo_open=True, hi_open=True)
        miss = num("inverse_miss", 0.0, 0.5, lo_open=True, hi_open=True)
        del hit, miss
        if self.mount is not None:
            if not isinstance(self.mount, MountPose):
                raise SettingsError("mount", f"MapperSettings.mount must be a MountPose, got {self.mount!r}")
            try:
                self.mount.validate()
            except (TypeError, ValueError) as exc:
                raise SettingsError("mount", f"MapperSettings.mount: {exc}") from None
        return self

    def to_dict(self) -> dict:
        """Plain JSON values (lists for pairs, an object or None for the mount);
        :meth:`from_dict` reads it back."""
        d = asdict(self)
        d["origin_cm"] = list(self.origin_cm)
        d["clamp_logodds"] = list(self.clamp_logodds)
        d["mount"] = None if self.mount is None else asdict(self.mount)
        return d

    @classmethod
    def from_dict(cls, d) -> "MapperSettings":
        """Settings from :meth:`to_dict`'s form, validated; missing fields take
        the defaults (but a missing ``bayes_clamp_high`` is None and a missing
        ``deskew`` is off: the map such settings were saved with), unknown
        ones are an error (they would be dropped silently).

        Raises
        ------
        SettingsError
            Naming the first bad field (``field`` is None when ``d`` is no object).
        """
        if not isinstance(d, dict):
            raise SettingsError(None, f"mapper settings must be an object, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise SettingsError(unknown[0], f"mapper settings: unknown field(s) {', '.join(unknown)}")
        kw = dict(d)
        # saved before the Bayesian map had its own upper bound: it had clamp_logodds'
        kw.setdefault("bayes_clamp_high", None)
        # saved before deskew was a setting: every beam was mapped from the stamp's pose
        kw.setdefault("deskew", False)
        for name in ("origin_cm", "clamp_logodds"):
            if name in kw:
                try:
                    kw[name] = tuple(kw[name])
                except TypeError:
                    raise SettingsError(name, f"MapperSettings.{name} must be a pair of numbers, "
                                        f"got {kw[name]!r}") from None
        if kw.get("mount") is not None:
            m = kw["mount"]
            if not isinstance(m, dict):
                raise SettingsError("mount", f"mapper settings: mount must be an object, got {m!r}")
            try:
                kw["mount"] = MountPose(**m)
            except TypeError as exc:
                raise SettingsError("mount", f"mapper settings: mount: {exc}") from None
        return cls(**kw).validate()
