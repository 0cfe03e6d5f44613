"""The systematic range error each simulated scanner has: what calibration corrects.

:class:`~irmap_gui.device.simulator.ReadingModel` reads ``inverse_m(true)``
of a scanner's nonlinearity, plus the Gaussian noise of its profile's eq. 1.
:func:`simulated_nonlinearity` names that nonlinearity for a profile
(``docs/simulator.md``, "Range error by scanner"):

* ``pb9-01``: the inverse of the paper's network (eq. 2), as always;
* ``urg-04lx``: :data:`URG_04LX_ERROR`, a small scale error and a slow ripple,
  within the URG-04LX's stated accuracy (±1 cm to 1 m, ±1 % beyond);
* any other profile: none (the reading is the true distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from irmap_gui.core.corrector import PAPER_CORRECTOR


@dataclass(frozen=True)
class RangeError:
    """A reading of ``d + scale d + ripple sin(2 pi d / period)`` (cm) at true distance ``d``.

    The derivative stays positive (``scale > -1`` and ``2 pi ripple / period < 1
    + scale``), so readings grow with distance and a corrector can undo them.
    """

    scale: float = 0.0
    ripple_cm: float = 0.0
    period_cm: float = 400.0

    def __post_init__(self):
        slope_min = 1.0 + self.scale - 2.0 * math.pi * abs(self.ripple_cm) / self.period_cm
        if not slope_min > 0.0:
            raise ValueError(f"range error {self} makes readings fall with distance somewhere")

    def error_cm(self, true_cm):
        """Reading minus true distance, cm."""
        d = np.asarray(true_cm, dtype=float)
        return self.scale * d + self.ripple_cm * np.sin(2.0 * math.pi * d / self.period_cm)

    def inverse_m(self, true_m):
        """The reading (m) at a true distance (m): the interface of a corrector's inverse."""
        d_cm = np.asarray(true_m, dtype=float) * 100.0
        return (d_cm + self.error_cm(d_cm)) / 100.0


#: The virtual URG-04LX's own error: 0.4 % long and a ±0.6 cm ripple of 4 m period,
#: at most 1.0 cm up to 1 m and 0.5 % + 0.6 cm beyond (the specification allows
#: 1 cm and 1 %); RMS 1.5 cm over the calibration plan's 20-560 cm.
URG_04LX_ERROR = RangeError(scale=0.004, ripple_cm=0.6, period_cm=400.0)

#: Profile name -> its simulated nonlinearity (anything with ``inverse_m``).
NONLINEARITIES = {"pb9-01": PAPER_CORRECTOR, "urg-04lx": URG_04LX_ERROR}

NO_ERROR = RangeError()


def simulated_nonlinearity(spec):
    """The nonlinearity the simulator gives the scanner of ``spec`` (see the module docstring)."""
    return NONLINEARITIES.get(getattr(spec, "name", None), NO_ERROR)


def describe(spec) -> str:
    """One phrase for the wizard and the docs: what the simulated scanner gets wrong."""
    name = getattr(spec, "name", None)
    if name == "pb9-01":
        return "the nonlinearity and noise of the paper"
    if name == "urg-04lx":
        return ("a small range error of its own (0.4 % long, with a ±0.6 cm ripple) and the "
                "noise of its profile")
    return "no systematic range error (the noise of its profile only)"
