"""The scan kernel's buffers in one object, and the call that unpacks them.

:func:`~irmap_gui.core.kernels.scan.map_scans_kernel` takes its scratch and
out buffers as plain arrays (numba compiles one specialisation for them, and
a typed container would cost a box and an unbox at every call). Here they are
built once for a window size and beam count, held together, and spread into
the compiled call by :func:`map_scans`, so a caller passes three objects where
the kernel takes forty-one arguments.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from irmap_gui.core.kernels.scan import map_scans_kernel


class KernelModel(NamedTuple):
    """The constants of a mapping run, in the order the kernel takes them.

    ``sig_a, sig_b, sig_c``: eq. 1; ``extent``: a return is traced to
    ``z + extent * sigma(z)`` (``bayes``); ``alpha``, ``r_max``: eqs. 9-10;
    ``lo, hi``: the log-odds clamp; ``half``: half-size of the local window
    (cells); ``mode``: ``MODE_BAYES`` / ``MODE_DIRECT`` / ``MODE_INVERSE``;
    ``hit_lo, miss_lo``: the inverse model's log-odds.
    """

    sig_a: float
    sig_b: float
    sig_c: float
    extent: float
    alpha: float
    r_max: float
    lo: float
    hi: float
    half: int
    mode: int
    hit_lo: float
    miss_lo: float


class Workspace:
    """Scratch and out buffers of the scan kernel for a ``(2 half + 1)^2``
    window and ``n_beams`` beams of at most ``m_cells`` cells each
    (``m_cells >= 2 r_max / cell + 8``).

    ``local``, ``touched``, ``state`` (``[0]`` touched cells of the last scan,
    ``[1]``, ``[2]`` its window origin, ``[6]`` scans mapped) and
    ``region_out`` are read back by the mapper; the rest is scratch. The
    kernel's docstring says what each holds.
    """

    __slots__ = ("local", "touched", "touched_list", "touched_row", "p_cache",
                 "product", "tmp_e", "tmp_g", "tmp_bits", "beam_n", "beam_li", "beam_r",
                 "state", "region_out", "buffers")

    def __init__(self, window_cells: int, n_beams: int, m_cells: int):
        w2 = int(window_cells) ** 2
        self.local = np.zeros(w2, dtype=np.float64)
        self.touched = np.zeros(w2, dtype=np.uint8)
        # +1: the kernel's branch-free append writes one slot past the list
        self.touched_list = np.zeros(w2 + 1, dtype=np.int64)
        self.touched_row = np.zeros(w2 + 1, dtype=np.int64)
        self.p_cache = np.zeros(w2, dtype=np.float64)
        self.product = np.ones(w2, dtype=np.float64)
        self.tmp_e = np.zeros(w2, dtype=np.float64)
        self.tmp_g = np.zeros(w2, dtype=np.float64)
        self.tmp_bits = np.zeros(w2, dtype=np.int64)
        self.beam_n = np.zeros(n_beams, dtype=np.int64)
        self.beam_li = np.zeros((n_beams, m_cells), dtype=np.int64)
        self.beam_r = np.zeros((n_beams, m_cells), dtype=np.float64)
        self.state = np.zeros(8, dtype=np.int64)
        self.region_out = np.zeros(4, dtype=np.int64)
        # in the kernel's order, built once: a call spreads one tuple
        self.buffers = (self.local, self.touched, self.touched_list, self.touched_row,
                        self.p_cache, self.product, self.tmp_e, self.tmp_g,
                        self.tmp_bits, self.beam_n, self.beam_li, self.beam_r, self.state,
                        self.region_out)

    def clear(self) -> None:
        """No local map, no scan mapped (the state of a new mapper)."""
        self.local.fill(0.0)
        self.touched.fill(0)
        self.state[:] = 0


def map_scans(log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind,
              model: KernelModel, ws: Workspace) -> None:
    """Map scans into the grid in place (the whole mapping step).

    Parameters
    ----------
    log_odds : (H, W) float64, counts : (H, W) uint32
        The global grid.
    lattice : (cell, ref_x, ref_y, d_row, d_col)
        Cell size, the world position of the mapper's initial cell (0, 0),
        and that cell's grid index after growth.
    sensor : (x, y, cos, sin), four (N,) float64
        Sensor pose of each scan.
    active : (N,) bool
    beam_cos, beam_sin : (N, B) or (1, B) float64
        Beam directions in the sensor frame, per scan or shared.
    z_cm : (N, B) float64, kind : (N, B) int8
    model : KernelModel
    ws : Workspace
        On return ``ws.state`` and ``ws.region_out`` say what was mapped.
    """
    map_scans_kernel(log_odds, counts, *lattice, *sensor, active, beam_cos, beam_sin, z_cm, kind,
                     *model, *ws.buffers)
