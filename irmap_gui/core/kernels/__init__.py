"""Compiled kernels of the mapper (numba, ``cache=True``).

One kernel maps whole scans: :func:`map_scans`. :class:`irmap_gui.core.mapper.Mapper`
calls it for one scan (``Mapper.step``) and for many (``Mapper.run``, used by
replay and by the benchmark), so what the benchmark times is what maps.
:func:`eq12_ratios` is the O(n) form of the sensor model (eqs. 8-12) that both
the kernel and :func:`irmap_gui.core.sensor_model.ray_likelihood_ratios` use.

The package, one job a module:

- :mod:`.codes`: beam kinds and mapping modes;
- :mod:`.fastmath`: exact ``exp``, ``log`` and scaled Gaussians over arrays;
- :mod:`.eq12`: eq. 12 in O(n), four beams at a time; the no-return ratios;
- :mod:`.reference`: eq. 12 written plainly in numpy (documentation and test oracle);
- :mod:`.traversal`: a beam's cells (grid traversal, order by distance);
- :mod:`.readings`: sensor poses, eq. 2 through a table, each beam's kind;
- :mod:`.scan`: the scan kernel and the grid's observed box;
- :mod:`.pipelined`: the ``bayes`` kernel on two threads, the same map bit for bit;
- :mod:`.workspace`: the scan kernel's buffers in one :class:`Workspace`,
  its constants in one :class:`KernelModel`, and :func:`map_scans`, the call.

Grid coordinates used here: the continuous column coordinate of a world point
is ``u = (x - x0) / cell + 0.5`` and the row coordinate ``v = (y0 - y) / cell + 0.5``,
so cell (row i, col j) covers ``[j, j + 1) x [i, i + 1)`` and its centre is at
``(j + 0.5, i + 0.5)``.

All kernels are exact: no approximation of the model. The one short-cut is to
skip ``exp`` where its argument is below -745.2, where ``exp`` returns 0.0 in
double precision anyway. Eq. 12's Gaussians are computed times ``2^600``, a
factor common to both likelihoods that cancels in the ratio: it is exact
(a power of two) and keeps the terms of a beam far from its reading out of
the subnormal range, where they would lose precision and every operation on
them would cost some hundred cycles.

The arithmetic kernels (:func:`eq12_ratios`, :func:`exp_array`,
:func:`gauss_array`, :func:`log_array`) are compiled with
``fastmath={"contract"}`` and nothing else: ``a * b + c`` may become one
fused multiply-add, rounded once instead of twice. No term is dropped or
reordered; results change by ulps (the exp and log stay within 1 ulp of
libm's).

Compiled with ``error_model="numpy"``: a division needs no zero test (each
division here is guarded or cannot see 0), which changes no result.
"""

from irmap_gui.core.kernels.codes import (
    BEAM_NO_RETURN, BEAM_RETURN, BEAM_SKIP, MODE_BAYES, MODE_DIRECT, MODE_INVERSE,
)
from irmap_gui.core.kernels.eq12 import LOG_RATIO_LIMIT, eq12_ratios, no_return_ratios
from irmap_gui.core.kernels.fastmath import EXP_UNDERFLOW, GAUSS_SCALE, exp_array, gauss_array, log_array
from irmap_gui.core.kernels.pipelined import TwoThreads
from irmap_gui.core.kernels.readings import classify_readings, nn_correct_cm, sensor_poses
from irmap_gui.core.kernels.scan import map_scans_kernel, observed_box
from irmap_gui.core.kernels.traversal import _sort_by_distance, trace_beam
from irmap_gui.core.kernels.workspace import KernelModel, Workspace, map_scans

__all__ = [
    "BEAM_NO_RETURN", "BEAM_RETURN", "BEAM_SKIP", "EXP_UNDERFLOW", "GAUSS_SCALE", "LOG_RATIO_LIMIT",
    "MODE_BAYES", "MODE_DIRECT", "MODE_INVERSE", "KernelModel", "TwoThreads", "Workspace", "classify_readings",
    "eq12_ratios", "exp_array", "gauss_array", "log_array", "map_scans", "map_scans_kernel",
    "nn_correct_cm", "no_return_ratios", "observed_box", "sensor_poses", "trace_beam",
    "_sort_by_distance",
]
