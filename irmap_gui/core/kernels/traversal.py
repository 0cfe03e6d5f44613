"""A beam's cells: the grid traversal (Amanatides and Woo) from the sensor
to the end of the beam's reach, and their order by centre distance."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _dda_start(u0, v0, du, dv, cell):
    """The start of the cell traversal (Amanatides and Woo) of :func:`trace_beam`
    and :func:`_trace_file`: the start cell, and per axis the step, the ray
    length to the first crossing and between crossings (cm)."""
    col = int(math.floor(u0))
    row = int(math.floor(v0))
    inf = math.inf
    if du > 0.0:
        step_c = 1
        t_max_c = (col + 1.0 - u0) / du * cell
        t_delta_c = cell / du
    elif du < 0.0:
        step_c = -1
        t_max_c = (u0 - col) / (-du) * cell
        t_delta_c = cell / (-du)
    else:
        step_c = 0
        t_max_c = inf
        t_delta_c = inf
    if dv > 0.0:
        step_r = 1
        t_max_r = (row + 1.0 - v0) / dv * cell
        t_delta_r = cell / dv
    elif dv < 0.0:
        step_r = -1
        t_max_r = (v0 - row) / (-dv) * cell
        t_delta_r = cell / (-dv)
    else:
        step_r = 0
        t_max_r = inf
        t_delta_r = inf
    return col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def trace_beam(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi, rows, cols, rs):
    """Cells that the beam's line passes through from the sensor to ``t_end`` cm
    (Amanatides-Woo), keeping those whose centre lies closer than ``r_max``.

    Parameters
    ----------
    u0, v0 : float
        Sensor position in continuous (column, row) grid coordinates.
    du, dv : float
        Unit direction of the beam in the same coordinates (dv = -sin).
    t_end : float
        Length of the beam's segment (cm); a cell is crossed when the segment
        enters it at a distance <= t_end.
    cell, r_max : float
        Cell size (cm) and maximum range (cm).
    row_lo, row_hi, col_lo, col_hi : int
        Half-open bounds of the grid in these coordinates; cells outside are
        not reported (the caller makes sure that every cell within ``r_max``
        lies inside).
    rows, cols : (m,) int64, rs : (m,) float64
        Receive the cells in traversal order with their centre distance (cm).

    Returns
    -------
    n : int
        Number of cells written.
    """
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    m = rows.shape[0]
    # the bounds as one unsigned comparison each, the two ends of the
    # segment as one
    n_row = np.uint64(row_hi - row_lo) if row_hi > row_lo else np.uint64(0)
    n_col = np.uint64(col_hi - col_lo) if col_hi > col_lo else np.uint64(0)
    t_stop = min(t_end, r_max + cell)
    while True:
        dx = col + 0.5 - u0
        dy = row + 0.5 - v0
        rc = math.sqrt(dx * dx + dy * dy) * cell
        if rc < r_max and np.uint64(row - row_lo) < n_row and np.uint64(col - col_lo) < n_col and n < m:
            un = np.uintp(n)
            rows[un] = row
            cols[un] = col
            rs[un] = rc
            n += 1
        if t_max_c < t_max_r:
            t = t_max_c
            col += step_c
            t_max_c += t_delta_c
        else:
            t = t_max_r
            row += step_r
            t_max_r += t_delta_r
        if t > t_stop:
            break
    return n


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _sort_by_distance(rows, cols, rs, n):
    """Stable insertion sort by centre distance (the traversal order is
    nearly sorted, so this costs little); ties keep traversal order.

    A beam's traversal order is as a rule already sorted: one branch-free
    pass (which vectorises) checks it and skips the sort, whose result would
    be the same order."""
    unsorted = False
    for i in range(1, n):
        unsorted |= rs[i - 1] > rs[i]
    if not unsorted:
        return
    for i in range(1, n):
        ri = rs[i]
        ro = rows[i]
        co = cols[i]
        j = i - 1
        while j >= 0 and rs[j] > ri:
            rs[j + 1] = rs[j]
            rows[j + 1] = rows[j]
            cols[j + 1] = cols[j]
            j -= 1
        rs[j + 1] = ri
        rows[j + 1] = ro
        cols[j + 1] = co


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _trace_file(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi,
                wr0, wc0, wsize, ncols, b, beam_li, beam_r, touched, touched_list, touched_g,
                nt, counts_flat):
    """:func:`trace_beam` and the filing of each cell fused in one pass
    (MODE_BAYES): the same cells, in the same order, with the same distances,
    written straight into row ``b`` of ``beam_li`` (window index) and
    ``beam_r``; each cell is listed in the scan's touched list (window index
    in ``touched_list``, flat grid index in ``touched_g``) when new, and its
    ``counts`` incremented. The window and grid indices are stepped with the
    traversal instead of computed from (row, col).

    Returns ``(n, nt, row0, col0, row1, col1, unsorted)``: the cells written,
    the new length of the touched list, the (reference-lattice) row and
    column of the first and the last cell written (rows and columns are
    monotone along a beam, so their box holds every cell of it), and whether
    a cell came closer than the one before it (then the row needs
    :func:`_sort_row_by_distance`; as a rule it does not).
    """
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    m = beam_li.shape[1]
    n_row = np.uint64(row_hi - row_lo) if row_hi > row_lo else np.uint64(0)
    n_col = np.uint64(col_hi - col_lo) if col_hi > col_lo else np.uint64(0)
    t_stop = min(t_end, r_max + cell)
    # window index and flat grid index of (row, col), stepped with it
    li = (row - wr0) * wsize + (col - wc0)
    gi = (row - row_lo) * ncols + (col - col_lo)
    dli_r = step_r * wsize
    dgi_r = step_r * ncols
    row0 = row
    col0 = col
    row1 = row
    col1 = col
    r_prev = 0.0
    unsorted = False
    while True:
        dx = col + 0.5 - u0
        dy = row + 0.5 - v0
        rc = math.sqrt(dx * dx + dy * dy) * cell
        if rc < r_max and np.uint64(row - row_lo) < n_row and np.uint64(col - col_lo) < n_col and n < m:
            if n == 0:
                row0 = row
                col0 = col
            row1 = row
            col1 = col
            un = np.uintp(n)
            beam_li[b, un] = li
            beam_r[b, un] = rc
            # the check that the cells come in order of distance, on the way
            unsorted |= rc < r_prev
            r_prev = rc
            uli = np.uintp(li)
            unt = np.uintp(nt)
            fresh = 1 - touched[uli]
            touched[uli] = 1
            touched_list[unt] = li
            touched_g[unt] = gi
            nt += fresh
            ugi = np.uintp(gi)
            c = counts_flat[ugi]
            if c < 4294967295:
                counts_flat[ugi] = c + 1
            n += 1
        if t_max_c < t_max_r:
            t = t_max_c
            col += step_c
            li += step_c
            gi += step_c
            t_max_c += t_delta_c
        else:
            t = t_max_r
            row += step_r
            li += dli_r
            gi += dgi_r
            t_max_r += t_delta_r
        if t > t_stop:
            break
    return n, nt, row0, col0, row1, col1, unsorted


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _sort_row_by_distance(li, rs, n):
    """:func:`_sort_by_distance` of one beam's row of ``beam_li`` and
    ``beam_r`` (the caller has checked that it is needed): the same stable
    order."""
    for i in range(1, n):
        ri = rs[i]
        lo = li[i]
        j = i - 1
        while j >= 0 and rs[j] > ri:
            rs[j + 1] = rs[j]
            li[j + 1] = li[j]
            j -= 1
        rs[j + 1] = ri
        li[j + 1] = lo


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _trace_mark(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi, m,
                wr0, wc0, wsize, ncols, end_row, end_col, local, touched, touched_list, touched_g,
                nt, counts_flat):
    """:func:`trace_beam` and the fixed model's marks fused in one pass
    (MODE_INVERSE, MODE_DIRECT): the same (at most ``m``) cells, each marked
    1 (free) in ``local`` unless marked already, listed once in the scan's
    touched list (window index in ``touched_list``, flat grid index in
    ``touched_g``) and counted; the last cell is marked 2 (occupied) when it
    is the cell ``(end_row, end_col)`` holding the reading's end.

    Returns ``(n, nt, row0, col0, row1, col1)``: the cells, the new length of
    the touched list, and the (reference-lattice) row and column of the
    first and last cell (whose box holds the beam's cells).
    """
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    n_row = np.uint64(row_hi - row_lo) if row_hi > row_lo else np.uint64(0)
    n_col = np.uint64(col_hi - col_lo) if col_hi > col_lo else np.uint64(0)
    t_stop = min(t_end, r_max + cell)
    li = (row - wr0) * wsize + (col - wc0)
    gi = (row - row_lo) * ncols + (col - col_lo)
    dli_r = step_r * wsize
    dgi_r = step_r * ncols
    row0 = row
    col0 = col
    row1 = row
    col1 = col
    li1 = li
    while True:
        dx = col + 0.5 - u0
        dy = row + 0.5 - v0
        rc = math.sqrt(dx * dx + dy * dy) * cell
        if rc < r_max and np.uint64(row - row_lo) < n_row and np.uint64(col - col_lo) < n_col and n < m:
            if n == 0:
                row0 = row
                col0 = col
            row1 = row
            col1 = col
            li1 = li
            uli = np.uintp(li)
            unt = np.uintp(nt)
            fresh = 1 - touched[uli]
            touched[uli] = 1
            touched_list[unt] = li
            touched_g[unt] = gi
            nt += fresh
            ugi = np.uintp(gi)
            c = counts_flat[ugi]
            if c < 4294967295:
                counts_flat[ugi] = c + 1
            if local[uli] < 1.0:
                local[uli] = 1.0
            n += 1
        if t_max_c < t_max_r:
            t = t_max_c
            col += step_c
            li += step_c
            gi += step_c
            t_max_c += t_delta_c
        else:
            t = t_max_r
            row += step_r
            li += dli_r
            gi += dgi_r
            t_max_r += t_delta_r
        if t > t_stop:
            break
    # occupied wins within a scan
    if n > 0 and row1 == end_row and col1 == end_col:
        local[np.uintp(li1)] = 2.0
    return n, nt, row0, col0, row1, col1
