"""Sensor profiles: a scanner described in a JSON file, read into a :class:`SensorSpec`.

The bundled profiles live in ``resources/sensors/`` (``pb9-01``,
``urg-04lx``, ``lms200``, and ``generic``, the one a user copies); any other
file of the same form can be named by its path. The format is described in
``docs/sensors.md``. Every field is checked on load and an error names the
file and the field, so a typo never turns into a silently wrong map.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from irmap_gui.core.spec import (CORRECTORS, PB9_01, READING_RULES, SWEEPS, MountPose,
                                 SensorSpec)
from irmap_gui.errors import FormatError

FORMAT_NAME = "irmap-sensor"
FORMAT_VERSION = 1
#: The profile old files and logs that say nothing about their scanner were made with.
DEFAULT_SENSOR = "pb9-01"

MAX_BEAMS = 10_000
MAX_PROFILE_BYTES = 1024 * 1024

_TOP = {"format", "version", "name", "model", "description", "beams", "range_cm",
        "below_min", "at_max", "scan_period_s", "sweep", "sigma", "corrector", "mount"}
_REQUIRED = ("format", "version", "name", "beams", "range_cm", "scan_period_s", "sigma")


class SensorProfileError(FormatError):
    """A sensor profile that cannot be read or does not validate.

    Attributes
    ----------
    path : str
        The file (or ``<profile>`` for a profile given as a dict).
    field : str or None
        The field at fault, dotted (``beams.step_deg``).
    """

    def __init__(self, path, message: str, field: str | None = None):
        self.path = str(path)
        self.field = field
        self.detail = message
        where = f"{self.path}: field {field!r}" if field else self.path
        super().__init__(f"{where}: {message}")


# -- reading fields -------------------------------------------------------------

def _get(d: dict, key: str, where: str, path, *, required=True, default=None):
    if key not in d:
        if required:
            raise SensorProfileError(path, "missing", f"{where}{key}")
        return default
    return d[key]


def _obj(v, field: str, path, allowed: set, required=()) -> dict:
    if not isinstance(v, dict):
        raise SensorProfileError(path, f"must be a JSON object, got {type(v).__name__}", field)
    unknown = sorted(set(v) - allowed)
    if unknown:
        raise SensorProfileError(path, f"unknown field(s) {', '.join(unknown)} "
                                 f"(known: {', '.join(sorted(allowed))})", field)
    for k in required:
        if k not in v:
            raise SensorProfileError(path, "missing", f"{field}.{k}" if field else k)
    return v


def _num(v, field: str, path, lo=None, hi=None, *, lo_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SensorProfileError(path, f"must be a number, got {type(v).__name__} {v!r}", field)
    x = float(v)
    if not math.isfinite(x):
        raise SensorProfileError(path, f"must be finite, got {v!r}", field)
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise SensorProfileError(path, f"must be {'>' if lo_open else '>='} {lo:g}, got {x:g}", field)
    if hi is not None and x > hi:
        raise SensorProfileError(path, f"must be <= {hi:g}, got {x:g}", field)
    return x


def _int(v, field: str, path, lo=None, hi=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SensorProfileError(path, f"must be an integer, got {type(v).__name__} {v!r}", field)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise SensorProfileError(path, f"must be in [{lo}, {hi}], got {v}", field)
    return v


def _str(v, field: str, path, choices=None) -> str:
    if not isinstance(v, str):
        raise SensorProfileError(path, f"must be a string, got {type(v).__name__} {v!r}", field)
    if choices is not None and v not in choices:
        raise SensorProfileError(path, f"must be one of {', '.join(choices)}, got {v!r}", field)
    return v


def _beams(b, path) -> dict:
    """SensorSpec fields of the beam layout (one of three forms, see docs/sensors.md)."""
    b = _obj(b, "beams", path, {"count", "step_deg", "first_deg", "centred", "angles_deg", "scip"})
    forms = [k for k in ("first_deg", "centred", "angles_deg", "scip") if k in b]
    if len(forms) != 1:
        raise SensorProfileError(path, "give exactly one of first_deg (with count and step_deg), "
                                 "centred (with count and step_deg), angles_deg or scip, got "
                                 f"{', '.join(forms) or 'none'}", "beams")
    form = forms[0]
    if form == "angles_deg":
        extra = sorted(set(b) - {"angles_deg", "count"})
        if extra:
            raise SensorProfileError(path, f"not with explicit angles: {', '.join(extra)}", "beams")
        a = b["angles_deg"]
        if not isinstance(a, list) or not 1 <= len(a) <= MAX_BEAMS:
            raise SensorProfileError(path, f"must be a list of 1 to {MAX_BEAMS} angles", "beams.angles_deg")
        angles = tuple(_num(x, f"beams.angles_deg[{i}]", path, -180.0, 180.0) for i, x in enumerate(a))
        for i in range(1, len(angles)):
            if not angles[i] > angles[i - 1]:
                raise SensorProfileError(path, f"angles must increase with the beam index: "
                                         f"[{i - 1}] = {angles[i - 1]:g}, [{i}] = {angles[i]:g}",
                                         "beams.angles_deg")
        if "count" in b and _int(b["count"], "beams.count", path, 1, MAX_BEAMS) != len(angles):
            raise SensorProfileError(path, f"count {b['count']} differs from the {len(angles)} angles",
                                     "beams.count")
        step = (angles[-1] - angles[0]) / (len(angles) - 1) if len(angles) > 1 else 0.0
        return {"n_beams": len(angles), "angular_step_deg": step, "angles_deg": angles}
    if form == "scip":
        extra = sorted(set(b) - {"scip"})
        if extra:
            raise SensorProfileError(path, f"not with scip: {', '.join(extra)}", "beams")
        sc = _obj(b["scip"], "beams.scip", path, {"amin", "amax", "afrt", "ares"},
                  ("amin", "amax", "afrt", "ares"))
        ares = _int(sc["ares"], "beams.scip.ares", path, 1, 1 << 20)
        amin = _int(sc["amin"], "beams.scip.amin", path, 0, ares)
        amax = _int(sc["amax"], "beams.scip.amax", path, 0, ares)
        afrt = _int(sc["afrt"], "beams.scip.afrt", path, 0, ares)
        if amax <= amin:
            raise SensorProfileError(path, f"amax {amax} must be above amin {amin}", "beams.scip.amax")
        if amax - amin + 1 > MAX_BEAMS:
            raise SensorProfileError(path, f"more than {MAX_BEAMS} beams", "beams.scip")
        # SCIP 2.0: step s looks at (s - AFRT) * 360 / ARES degrees, counterclockwise
        return {"n_beams": amax - amin + 1, "angular_step_deg": 360.0 / ares,
                "first_angle_deg": (amin - afrt) * 360.0 / ares}
    n = _int(_get(b, "count", "beams.", path), "beams.count", path, 1, MAX_BEAMS)
    step = _num(_get(b, "step_deg", "beams.", path), "beams.step_deg", path, 0.0, 360.0, lo_open=True)
    if form == "centred":
        if b["centred"] is not True:
            raise SensorProfileError(path, "must be true (or left out)", "beams.centred")
        first = None
        span_lo = -(n - 1) / 2.0 * step
    else:
        first = _num(b["first_deg"], "beams.first_deg", path, -180.0, 180.0)
        span_lo = first
    if span_lo + (n - 1) * step > 180.0 + 1e-9 or span_lo < -180.0 - 1e-9:
        raise SensorProfileError(path, f"{n} beams {step:g} deg apart from {span_lo:g} deg leave "
                                 "the -180..180 deg range", "beams")
    return {"n_beams": n, "angular_step_deg": step, "first_angle_deg": first}


def spec_from_dict(d, path="<profile>") -> SensorSpec:
    """A validated :class:`SensorSpec` from a profile's JSON content.

    Raises
    ------
    SensorProfileError
        Naming the file and the first bad field.
    """
    d = _obj(d, "", path, _TOP)
    for k in _REQUIRED:
        _get(d, k, "", path)
    if d["format"] != FORMAT_NAME:
        raise SensorProfileError(path, f"must be {FORMAT_NAME!r}, got {d['format']!r}", "format")
    if _int(d["version"], "version", path, 1, 1 << 30) != FORMAT_VERSION:
        raise SensorProfileError(path, f"version {d['version']} is not read by this irmap "
                                 f"(it reads {FORMAT_VERSION})", "version")
    kw: dict = {"name": _str(d["name"], "name", path)}
    if not kw["name"]:
        raise SensorProfileError(path, "must not be empty", "name")
    kw["model"] = _str(d.get("model", kw["name"]), "model", path)
    if "description" in d:
        _str(d["description"], "description", path)
    kw.update(_beams(d["beams"], path))

    r = _obj(d["range_cm"], "range_cm", path, {"min", "max", "r_max"}, ("min", "max"))
    lo = _num(r["min"], "range_cm.min", path, 0.0)
    hi = _num(r["max"], "range_cm.max", path, 0.0, 1e6, lo_open=True)
    if not hi > lo:
        raise SensorProfileError(path, f"max {hi:g} must be above min {lo:g}", "range_cm.max")
    r_max = _num(r.get("r_max", hi), "range_cm.r_max", path, 1.0, 10000.0)
    if not lo < r_max <= hi:
        raise SensorProfileError(path, f"r_max {r_max:g} must be in (min, max] = ({lo:g}, {hi:g}]",
                                 "range_cm.r_max")
    kw.update(min_range_cm=lo, max_range_cm=hi, r_max_cm=r_max)
    kw["below_min"] = _str(d.get("below_min", "reading"), "below_min", path, READING_RULES)
    kw["at_max"] = _str(d.get("at_max", "reading"), "at_max", path, READING_RULES)

    period = _num(d["scan_period_s"], "scan_period_s", path, 0.0, 60.0, lo_open=True)
    kw["scan_period_s"] = period
    sw = _obj(d.get("sweep", {}), "sweep", path, {"direction", "time_s"})
    kw["sweep"] = _str(sw.get("direction", "ccw"), "sweep.direction", path, SWEEPS)
    kw["sweep_time_s"] = _num(sw.get("time_s", period), "sweep.time_s", path, 0.0, period)
    kw["sweep_s"] = kw["sweep_time_s"]  # what the pose stage deskews over: this scanner's, not the PB9-01's

    sg = _obj(d["sigma"], "sigma", path, {"coeffs", "source"}, ("coeffs",))
    c = sg["coeffs"]
    if not isinstance(c, list) or len(c) != 3:
        raise SensorProfileError(path, f"must be a list [a, b, c] of sigma(d) = a d^2 + b d + c "
                                 f"(cm), got {c!r}", "sigma.coeffs")
    coeffs = tuple(_num(v, f"sigma.coeffs[{i}]", path) for i, v in enumerate(c))
    if "source" in sg:
        _str(sg["source"], "sigma.source", path)
    # sigma must be positive wherever the mapper uses it, (0, r_max]
    a, b, c0 = coeffs
    cand = [0.0, r_max] + ([-b / (2 * a)] if a != 0.0 and 0.0 < -b / (2 * a) < r_max else [])
    if min(a * x * x + b * x + c0 for x in cand) <= 0.0:
        raise SensorProfileError(path, f"sigma(d) = {a:g} d^2 + {b:g} d + {c0:g} is <= 0 somewhere "
                                 f"in [0, {r_max:g}] cm", "sigma.coeffs")
    kw["sigma_coeffs"] = coeffs
    kw["corrector"] = _str(d.get("corrector", "identity"), "corrector", path, CORRECTORS)

    m = _obj(d.get("mount", {}), "mount", path, {"x_cm", "y_cm", "theta_deg", "theta_rad"})
    if "theta_deg" in m and "theta_rad" in m:
        raise SensorProfileError(path, "give theta_deg or theta_rad, not both", "mount")
    if "theta_rad" in m:
        theta = _num(m["theta_rad"], "mount.theta_rad", path, -math.pi, math.pi)
    else:
        theta = math.radians(_num(m.get("theta_deg", 0.0), "mount.theta_deg", path, -180.0, 180.0))
    mount = MountPose(x_cm=_num(m.get("x_cm", 0.0), "mount.x_cm", path),
                      y_cm=_num(m.get("y_cm", 0.0), "mount.y_cm", path), theta_rad=theta)
    try:
        mount.validate()
    except ValueError as exc:
        raise SensorProfileError(path, str(exc), "mount") from None
    kw["mount"] = mount
    return SensorSpec(**kw)


def spec_to_dict(spec: SensorSpec) -> dict:
    """The profile JSON of a spec; :func:`spec_from_dict` gives the same spec back."""
    if spec.angles_deg is not None:
        beams = {"angles_deg": list(spec.angles_deg)}
    elif spec.first_angle_deg is not None:
        beams = {"count": spec.n_beams, "first_deg": spec.first_angle_deg,
                 "step_deg": spec.angular_step_deg}
    else:
        beams = {"count": spec.n_beams, "step_deg": spec.angular_step_deg, "centred": True}
    return {
        "format": FORMAT_NAME, "version": FORMAT_VERSION, "name": spec.name, "model": spec.model,
        "beams": beams,
        "range_cm": {"min": spec.min_range_cm, "max": spec.max_range_cm, "r_max": spec.r_max_cm},
        "below_min": spec.below_min, "at_max": spec.at_max,
        "scan_period_s": spec.scan_period_s,
        "sweep": {"direction": spec.sweep, "time_s": spec.sweep_time_s},
        "sigma": {"coeffs": [float(v) for v in spec.sigma_coeffs]},
        "corrector": spec.corrector,
        "mount": _mount_dict(spec.mount),
    }


def _mount_dict(mount: MountPose) -> dict:
    # degrees read best; radians when degrees would not give the same bits back
    deg = math.degrees(mount.theta_rad)
    key, value = ("theta_deg", deg) if math.radians(deg) == mount.theta_rad else ("theta_rad", mount.theta_rad)
    return {"x_cm": mount.x_cm, "y_cm": mount.y_cm, key: value}


def load_sensor(name_or_path) -> SensorSpec:
    """The :class:`SensorSpec` of a bundled profile (``"urg-04lx"``) or of a profile file.

    Raises
    ------
    SensorProfileError
        The file is not a valid profile (the message names file and field).
    FileNotFoundError
        No such bundled profile or file.
    """
    from irmap_gui.resources import sensor_path

    if isinstance(name_or_path, SensorSpec):
        return name_or_path
    p = sensor_path(str(name_or_path)) if not isinstance(name_or_path, Path) else name_or_path
    try:
        raw = p.read_bytes()
    except OSError as exc:
        from irmap_gui.errors import os_error_message

        raise SensorProfileError(p, os_error_message(exc, p)) from None
    if len(raw) > MAX_PROFILE_BYTES:
        raise SensorProfileError(p, f"larger than {MAX_PROFILE_BYTES} bytes; not a sensor profile")
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SensorProfileError(p, f"not valid JSON: {exc}") from None
    return spec_from_dict(d, p)


def with_sigma(spec: SensorSpec, coeffs) -> SensorSpec:
    """``spec`` with other eq. 1 coefficients (a calibration's)."""
    return dataclasses.replace(spec, sigma_coeffs=tuple(float(v) for v in coeffs))


class IdentityCorrector:
    """The corrector of a scanner whose readings need none: eq. 2 is the identity."""

    def correct_cm(self, reading_cm):
        return np.asarray(reading_cm, dtype=float).copy()

    def __repr__(self) -> str:
        return "IdentityCorrector()"


IDENTITY_CORRECTOR = IdentityCorrector()


def default_corrector(spec: SensorSpec):
    """The profile's default corrector: the paper's eq. 2 network or :data:`IDENTITY_CORRECTOR`."""
    if spec.corrector == "paper":
        from irmap_gui.core.corrector import PAPER_CORRECTOR

        return PAPER_CORRECTOR
    return IDENTITY_CORRECTOR


def default_correction(spec: SensorSpec, calibrated: bool = False) -> str:
    """The mapper's ``correction`` for a scanner when none is asked for: ``nn``
    where the profile names a corrector (the PB9-01's network) or a
    calibration gives one, ``raw`` for a scanner whose readings need none."""
    return "nn" if calibrated or spec.corrector != "identity" else "raw"


def settings_for(spec: SensorSpec, settings=None):
    """Mapper settings for a scanner: ``settings`` (default ``MapperSettings()``) with the
    profile's R_max. For the PB9-01 the default settings are unchanged."""
    from irmap_gui.core.settings import MapperSettings

    s = settings if settings is not None else MapperSettings()
    if s.r_max_cm == spec.r_max_cm:
        return s
    return dataclasses.replace(s, r_max_cm=float(spec.r_max_cm)).validate()


__all__ = ["DEFAULT_SENSOR", "IDENTITY_CORRECTOR", "default_correction", "default_corrector", "PB9_01", "SensorProfileError", "load_sensor", "settings_for",
           "spec_from_dict", "spec_to_dict", "with_sigma"]
