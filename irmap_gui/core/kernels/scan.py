"""The scan kernel: whole scans traced, weighed (eq. 12 or a baseline) and
added to the grid in one compiled call, and the grid's observed box.

Call it through :func:`irmap_gui.core.kernels.map_scans`, which takes the
scratch buffers as one :class:`~irmap_gui.core.kernels.workspace.Workspace`.

A ``bayes`` scan is :func:`_trace_scan` (its geometry, which reads nothing of
the map's log-odds) then :func:`_weigh_scan` (eq. 12 from the map before the
scan, and the merge); :mod:`.pipelined` runs the same two on two threads.
Both are inlined (``inline="always"``), so each kernel compiles as one
function, as fast to compile as before the split."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.kernels.codes import (
    BEAM_NO_RETURN, BEAM_RETURN, BEAM_SKIP, MODE_BAYES, MODE_DIRECT, MODE_INVERSE,
)
from irmap_gui.core.kernels.eq12 import _fold_ratio, eq12_ratios, no_return_ratios
from irmap_gui.core.kernels.fastmath import exp_array, log_array
from irmap_gui.core.kernels.traversal import _sort_row_by_distance, _trace_file, _trace_mark


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _trace_scan(u0, v0, cs, sn, beam_cos, beam_sin, z_row, kind_row, sig_a, sig_b, sig_c, extent,
                r_max, cell, d_row, d_col, nrows, ncols, wr0, wc0, wsize, beam_n, beam_li, beam_r,
                touched, touched_list, touched_row, counts_flat, box):
    """The geometry of one scan (MODE_BAYES): every beam traced and filed
    (:func:`_trace_file`), sorted by distance where needed, its cells counted
    in ``counts_flat`` and listed once in ``touched_list`` (window index) and
    ``touched_row`` (flat grid index), ``touched`` marking them; ``box``
    (row0, row1, col0, col1, inclusive, grid indices) grows to hold them.
    Reads nothing of the map's log-odds, so it can run ahead of the scans
    before it (:mod:`.pipelined`). Returns the number of touched cells."""
    nt = 0
    for b in range(beam_cos.shape[0]):
        beam_n[b] = 0
        kb = kind_row[b]
        if kb == BEAM_SKIP:
            continue
        # world direction = sensor heading rotated by the beam angle
        wx = cs * beam_cos[b] - sn * beam_sin[b]
        wy = sn * beam_cos[b] + cs * beam_sin[b]
        if kb == BEAM_RETURN:
            z = z_row[b]
            sigma = (sig_a * z + sig_b) * z + sig_c
            t_end = z + extent * sigma
            if t_end > r_max:
                t_end = r_max
        else:
            t_end = r_max
        n, nt, i0, j0, i1, j1, unsorted = _trace_file(
            u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row,
            -d_col, ncols - d_col, wr0, wc0, wsize, ncols, b, beam_li, beam_r,
            touched, touched_list, touched_row, nt, counts_flat)
        if n == 0:
            continue
        for i in (i0 + d_row, i1 + d_row):
            if i < box[0]:
                box[0] = i
            if i > box[1]:
                box[1] = i
        for j in (j0 + d_col, j1 + d_col):
            if j < box[2]:
                box[2] = j
            if j > box[3]:
                box[3] = j
        if unsorted:
            _sort_row_by_distance(beam_li[b], beam_r[b], n)
        beam_n[b] = n
    return nt


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _weigh_scratch(m, nbeam):
    """The scratch arrays of :func:`_weigh_scan` for beams of at most ``m`` cells."""
    return (np.empty(m, np.float64), np.empty(nbeam, np.int64), np.empty(nbeam, np.int64),
            np.empty(m + 1, np.int64), np.empty(4, np.int64), np.empty(4, np.int64),
            np.empty(4, np.float64), np.empty(4, np.float64), np.empty((m, 4), np.float64),
            np.empty((m, 4), np.float64), np.empty((m, 4), np.float64), np.empty((m, 4), np.float64),
            np.empty((m, 4), np.float64), np.empty((m, 4), np.float64), np.empty((m, 4), np.int64))


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _weigh_scan(z_row, kind_row, beam_n, beam_li, beam_r, touched_list, touched_row, nt, keep,
                lo_flat, lo, hi, sig_a, sig_b, sig_c, alpha, r_max, local, touched,
                p_cache, product, tmp_e, tmp_g, tmp_bits, scratch):
    """Eq. 12 for one traced scan (:func:`_trace_scan`'s output) from the map
    before it, and eq. 7: its evidence added to ``lo_flat``, clamped. With
    ``keep`` the scan's local map stays in ``local``; otherwise ``local`` and
    ``touched`` are cleared on the way."""
    ratio, order, order_in, n_count, b4, n4, z4, sig4, g4, h4, pd4, u4, e4, out4, bits4 = scratch
    nbeam = kind_row.shape[0]
    # p(o) of every touched cell from the map before the scan, once
    for t in range(nt):
        tmp_e[t] = -lo_flat[np.uintp(touched_row[t])]
    exp_array(tmp_e, nt, tmp_g, tmp_bits)
    for t in range(nt):
        li = np.uintp(touched_list[t])
        p_cache[li] = 1.0 / (1.0 + tmp_g[t])
        product[li] = 1.0
    # returns four at a time, grouped by length so the lanes are alike
    nret = 0
    n_top = 0
    for b in range(nbeam):
        n = beam_n[b]
        if n == 0:
            continue
        if kind_row[b] == BEAM_RETURN:
            order_in[nret] = b
            nret += 1
            n_top = max(n_top, n)
        else:
            b_li = beam_li[b]
            no_return_ratios(beam_r[b], p_cache, b_li, n, alpha, r_max, ratio)
            for k in range(n):
                _fold_ratio(b_li[k], ratio[k], product, local)
    # stable counting sort by cell count (beam order within a count)
    for v in range(n_top + 1):
        n_count[v] = 0
    for i in range(nret):
        n_count[beam_n[order_in[i]]] += 1
    start = 0
    for v in range(n_top + 1):
        c = n_count[v]
        n_count[v] = start
        start += c
    for i in range(nret):
        b = order_in[i]
        v = beam_n[b]
        order[n_count[v]] = b
        n_count[v] += 1
    for grp in range(0, nret, 4):
        for l in range(4):
            if grp + l < nret:
                b = order[grp + l]
                z = z_row[b]
                b4[l] = b
                n4[l] = beam_n[b]
                z4[l] = z
                sig4[l] = (sig_a * z + sig_b) * z + sig_c
            else:
                b4[l] = order[grp]
                n4[l] = 0
                z4[l] = 1.0
                sig4[l] = 1.0
        eq12_ratios(beam_r, beam_li, p_cache, b4, n4, z4, sig4, alpha, r_max,
                    g4, h4, pd4, u4, e4, bits4, out4, True, product, local)
    # the log of each cell's product (in [1e-280, 1e280]), vectorised
    for t in range(nt):
        tmp_e[t] = product[np.uintp(touched_list[t])]
    log_array(tmp_e, nt, tmp_g, tmp_bits)
    # eq. 7: add the local map to the global one, clamp
    if keep:
        # the last scan's local map stays for the caller
        for t in range(nt):
            li = np.uintp(touched_list[t])
            gi = np.uintp(touched_row[t])
            ev = local[li] + tmp_g[t]
            local[li] = ev
            lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
    else:
        # the others' are cleared on the way (nothing left to clear)
        for t in range(nt):
            li = np.uintp(touched_list[t])
            gi = np.uintp(touched_row[t])
            ev = local[li] + tmp_g[t]
            local[li] = 0.0
            touched[li] = 0
            lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def map_scans_kernel(log_odds, counts, cell, ref_x, ref_y, d_row, d_col,
                      sensor_x, sensor_y, sensor_cos, sensor_sin, active,
                      beam_cos, beam_sin, z_cm, kind,
                      sig_a, sig_b, sig_c, extent, alpha, r_max, lo, hi, half, mode,
                      hit_lo, miss_lo,
                      local, touched, touched_list, touched_row, p_cache, product,
                      tmp_e, tmp_g, tmp_bits, beam_n, beam_li, beam_r, state, region_out):
    """Map scans into the grid (in place): the whole mapping step.

    Parameters
    ----------
    log_odds : (H, W) float64, counts : (H, W) uint32
        The global grid, changed in place.
    cell, ref_x, ref_y : float
        Cell size and the reference lattice: the world position of the centre
        of the mapper's initial cell (0, 0). Beams are traced in this lattice,
        whatever the grid's growth, so the map does not depend on when and
        how the grid grew.
    d_row, d_col : int
        Grid index of the reference cell (0, 0): rows and columns added above
        and to the left by growth.
    sensor_x, sensor_y, sensor_cos, sensor_sin : (N,) float64
        Sensor pose of each scan in the world (cm; cos and sin of its heading).
    active : (N,) bool
        Scans to map (False: skipped, e.g. a bad pose).
    beam_cos, beam_sin : (N, B) or (1, B) float64
        Beam directions in the sensor frame: one row per scan (each beam's
        direction at its own moment of the sweep, ``MapperSettings.deskew``)
        or one row shared by every scan.
    z_cm : (N, B) float64
        Corrected readings (cm), used where ``kind == BEAM_RETURN``.
    kind : (N, B) int8
        BEAM_RETURN, BEAM_NO_RETURN or BEAM_SKIP.
    sig_a, sig_b, sig_c : float
        Eq. 1 coefficients.
    extent : float
        MODE_BAYES: a return's beam is traced to ``z + extent * sigma(z)``
        (``MapperSettings.extent_sigma``).
    alpha, r_max : float
    lo, hi : float
        Log-odds clamp.
    half : int
        Half-size of the local window (cells); the window is
        ``(2 half + 1)^2`` around the cell containing the sensor and must
        lie inside the grid.
    mode : int
        MODE_BAYES, MODE_DIRECT or MODE_INVERSE.
    hit_lo, miss_lo : float
        Log-odds of a hit and a miss (MODE_INVERSE).
    local : ((2 half + 1)^2,) float64, touched : same shape, uint8
        The local map, window-indexed; all zero where ``touched`` is unset.
        On return they hold the last mapped scan's local map: its evidence
        in log-odds (MODE_BAYES), or 1 = miss / 2 = hit.
    touched_list, touched_row : ((2 half + 1)^2 + 1,) int64
        Window index and flat grid index ``row * W + col`` of the touched
        cells of the last scan.
    p_cache, product : ((2 half + 1)^2,) float64
        Scratch: p(o) of each touched cell before the scan (computed once
        per cell and scan, after every beam has been traced), and the running
        product of its beams' ratios (folded into ``local`` before it could
        leave [1e-280, 1e280]), so there is one ``log`` per cell, not per beam.
    tmp_e, tmp_g : ((2 half + 1)^2,) float64, tmp_bits : same, int64
        Scratch of the p(o) pass.
    beam_n : (B,) int64, beam_li : (B, m) int64, beam_r : (B, m) float64
        Scratch: each beam's cells (window index, centre distance), with
        ``m >= 2 r_max / cell + 8``.
    state : (8,) int64
        In/out: [0] number of touched cells of the last scan, [1], [2] window
        origin (row, col) of the last scan. Out: [6] scans mapped.
    region_out : (4,) int64
        Out: bounding box (row0, row1, col0, col1), half-open, of the cells
        changed by all the scans; (0, 0, 0, 0) when none.
    """
    nrows, ncols = log_odds.shape
    wsize = 2 * half + 1
    nscan, nbeam = z_cm.shape
    m = int(2.0 * r_max / cell) + 8
    scratch = _weigh_scratch(m, nbeam)
    # the Bayes scans' changed box, inclusive (see _trace_scan)
    box = np.empty(4, np.int64)
    box[0] = nrows
    box[1] = -1
    box[2] = ncols
    box[3] = -1
    inv_cell = 1.0 / cell
    rr0 = nrows
    rr1 = -1
    cc0 = ncols
    cc1 = -1
    n_scans = 0
    bayes = mode == MODE_BAYES
    lo_flat = log_odds.reshape(-1)
    counts_flat = counts.reshape(-1)
    last = -1
    for s in range(nscan):
        if active[s]:
            last = s
    for s in range(nscan):
        if not active[s]:
            continue
        # clear the previous scan's local map (only what it touched)
        nt = state[0]
        for t in range(nt):
            li = np.uintp(touched_list[t])
            local[li] = 0.0
            touched[li] = 0
        nt = 0
        u0 = (sensor_x[s] - ref_x) * inv_cell + 0.5
        v0 = (ref_y - sensor_y[s]) * inv_cell + 0.5
        wr0 = int(math.floor(v0)) - half
        wc0 = int(math.floor(u0)) - half
        state[1] = wr0 + d_row
        state[2] = wc0 + d_col
        cs = sensor_cos[s]
        sn = sensor_sin[s]
        row = s if beam_cos.shape[0] > 1 else 0
        bc = beam_cos[row]
        bs = beam_sin[row]
        if bayes:
            nt = _trace_scan(u0, v0, cs, sn, bc, bs, z_cm[s], kind[s], sig_a, sig_b, sig_c,
                             extent, r_max, cell, d_row, d_col, nrows, ncols, wr0, wc0, wsize,
                             beam_n, beam_li, beam_r, touched, touched_list, touched_row, counts_flat, box)
            _weigh_scan(z_cm[s], kind[s], beam_n, beam_li, beam_r, touched_list, touched_row, nt,
                        s == last, lo_flat, lo, hi, sig_a, sig_b, sig_c, alpha, r_max, local, touched,
                        p_cache, product, tmp_e, tmp_g, tmp_bits, scratch)
            state[0] = nt if s == last else 0
            n_scans += 1
            continue
        for b in range(nbeam):
            beam_n[b] = 0
            kb = kind[s, b]
            if kb == BEAM_SKIP or (kb == BEAM_NO_RETURN and mode == MODE_DIRECT):
                continue
            # world direction = sensor heading rotated by the beam angle
            wx = cs * bc[b] - sn * bs[b]
            wy = sn * bc[b] + cs * bs[b]
            z = z_cm[s, b]
            t_end = min(z, r_max) if kb == BEAM_RETURN else r_max
            end_row = -1
            end_col = -1
            if kb == BEAM_RETURN:
                # the cell containing the reading's end point (a hit)
                end_col = int(math.floor(u0 + wx * z * inv_cell))
                end_row = int(math.floor(v0 - wy * z * inv_cell))
            # traced and marked in one pass; touched_row holds the flat grid index
            n, nt, i0, j0, i1, j1 = _trace_mark(
                u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row, -d_col, ncols - d_col, m,
                wr0, wc0, wsize, ncols, end_row, end_col, local, touched, touched_list, touched_row,
                nt, counts_flat)
            if n == 0:
                continue
            for i in (i0 + d_row, i1 + d_row):
                if i < rr0:
                    rr0 = i
                if i > rr1:
                    rr1 = i
            for j in (j0 + d_col, j1 + d_col):
                if j < cc0:
                    cc0 = j
                if j > cc1:
                    cc1 = j
            beam_n[b] = n
        for t in range(nt):
            li = np.uintp(touched_list[t])
            gi = np.uintp(touched_row[t])
            x = lo_flat[gi]
            if mode == MODE_INVERSE:
                if local[li] == 2.0:
                    x = x + hit_lo
                else:
                    x = x + miss_lo
            else:
                # direct: every reading is plotted and stays plotted; a crossing
                # beam frees only cells no reading has marked
                if local[li] == 2.0 or x >= hi:
                    x = hi
                else:
                    x = lo
            lo_flat[gi] = min(max(x, lo), hi)
        state[0] = nt
        n_scans += 1
    state[6] = n_scans
    rr0 = min(rr0, box[0])
    rr1 = max(rr1, box[1])
    cc0 = min(cc0, box[2])
    cc1 = max(cc1, box[3])
    if rr1 >= rr0:
        region_out[0] = rr0
        region_out[1] = rr1 + 1
        region_out[2] = cc0
        region_out[3] = cc1 + 1
    else:
        region_out[0] = 0
        region_out[1] = 0
        region_out[2] = 0
        region_out[3] = 0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def observed_box(log_odds, counts, out):
    """Bounding box of the cells that differ from an empty grid.

    A cell differs when it was observed (count > 0) or its log-odds is not 0.
    ``out`` receives ``(row0, row1, col0, col1)``, half-open; all zeros when
    every cell is as in an empty grid.
    """
    H, W = log_odds.shape
    r0 = H
    r1 = -1
    c0 = W
    c1 = -1
    for i in range(H):
        first = -1
        last = -1
        for j in range(W):
            if counts[i, j] != 0 or log_odds[i, j] != 0.0:
                first = j
                break
        if first < 0:
            continue
        for j in range(W - 1, first - 1, -1):
            if counts[i, j] != 0 or log_odds[i, j] != 0.0:
                last = j
                break
        if i < r0:
            r0 = i
        r1 = i
        if first < c0:
            c0 = first
        if last > c1:
            c1 = last
    if r1 < 0:
        out[0] = 0
        out[1] = 0
        out[2] = 0
        out[3] = 0
    else:
        out[0] = r0
        out[1] = r1 + 1
        out[2] = c0
        out[3] = c1 + 1
