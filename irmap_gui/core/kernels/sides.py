"""The ``bayes`` scan kernel on two cores, each scan's cells split by the
side of its own heading line.

A scan's beams leave the sensor origin; the line through the origin along
the sensor's heading divides the plane, and a ray from the origin never
crosses it. Thread 0 owns the cells whose centre lies left of the line,
thread 1 those right of it (:func:`_left`; a centre on the line is right).
Each thread traces and weighs the beams that can reach its side beyond a
small disc around the origin (the *zone*, centre distance below
``zone_cells`` cells): a beam whose direction is more than
:func:`straddle_limit` off the line (its sine) reaches one side only there
(the centre of a cell the ray passes through lies within half a cell
diagonal of the ray); the few beams near the line are traced by both.

The bits are the one-thread kernel's (:func:`.scan._weigh_scan`):

- a beam's ratios (eq. 12 or the no-return ratio) depend on that beam alone,
  whatever the other lanes of its group of four, so each thread groups its
  own beams;
- a cell's evidence is the fold of its beams' ratios in the one-thread
  order (the no-return beams in beam order, then the return beams' groups of
  four in order of length, cell by cell, lane by lane); so each thread
  writes its ratios into rows and, once both threads have traced, folds
  them in that order (from both threads' beam lengths). A cell outside the
  zone on a thread's side is reached only by that thread's beams; a cell of
  the zone is reached by beams of both, and the thread of its side folds it
  from both threads' rows. Beams sort their cells by centre distance, so a
  beam's zone cells are the start of its row.

Per scan ``k`` each thread traces its beams (into one of two sets of rows,
so the other may still read the scan before), waits until the other has
written scan ``k - 1``, reads p(o) of its cells, computes its ratios,
publishes them, waits for the other's (which also says that the other has
read the map before scan ``k``), folds and writes its own cells and
publishes that. The hand-over is two counters per thread (acquire/release
atomics, :mod:`.sync`); a waiting thread spins a while, then sleeps on a
futex. The last scan of a call is mapped by the one-thread kernel, which
leaves the local map, its list and the state as one thread does; the counts,
the changed box and the counters come out the same (each cell is counted by
the thread that writes it, boxes are merged).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.kernels.codes import BEAM_NO_RETURN, BEAM_RETURN, BEAM_SKIP
from irmap_gui.core.kernels.eq12 import _fold_ratio, eq12_ratios, no_return_ratios
from irmap_gui.core.kernels.fastmath import exp_array, log_array
from irmap_gui.core.kernels.scan import _weigh_scratch
from irmap_gui.core.kernels.sync import (
    cycle_counter, fetch_add, futex_wait, futex_wake, load_acquire, spin_pause, thread_cpu_ns,
)
from irmap_gui.core.kernels.traversal import _dda_start, _sort_row_by_distance

# cells of the shared ``sync`` array (thread t's at + 8 t, a cache line apart)
_RATIOS = 0    # scans whose ratios thread t has published
_WRITTEN = 1   # scans whose cells thread t has written
_SLEEPS = 16   # thread t may be asleep
_ABORT = 32    # nonzero: stop (an error in the other thread)
#: Spins (some 20-40 us) before a waiting thread sleeps until the cell changes.
_SPINS = 300

#: Default radius of the zone around the sensor, in cells.
ZONE_CELLS = 8.0
_HALF_DIAGONAL = 0.7071067811865476


def straddle_limit(zone_cells: float) -> float:
    """The sine of a beam's angle to the heading line below which the beam
    may reach both sides outside the zone: a cell centre at distance
    ``>= R`` (cells) from the origin on a ray at angle ``a`` lies at least
    ``(R - h) sin a - h`` from the line (``h`` half a cell diagonal); 2 %
    margin for the rounding of the traversal."""
    return 1.02 * _HALF_DIAGONAL / (float(zone_cells) - _HALF_DIAGONAL)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def _trace_own(u0, v0, du, dv, t_end, cell, r_max, row_lo, row_hi, col_lo, col_hi,
               wr0, wc0, wsize, ncols, b, beam_li, beam_r, touched, touched_list, touched_g, nt,
               counts_flat, rz, cs, sn, left, own):
    """:func:`.traversal._trace_file` (the same cells, order and distances)
    counting only the cells this thread writes: outside the zone (centre
    distance ``rz``) on its side (``left``); ``own`` marks them along the
    touched list (1; 0 for the others)."""
    col, row, step_c, t_max_c, t_delta_c, step_r, t_max_r, t_delta_r = _dda_start(u0, v0, du, dv, cell)
    n = 0
    m = beam_li.shape[1]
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
            unsorted |= rc < r_prev
            r_prev = rc
            uli = np.uintp(li)
            unt = np.uintp(nt)
            fresh = 1 - touched[uli]
            touched[uli] = 1
            touched_list[unt] = li
            touched_g[unt] = gi
            mine = rc >= rz and (cs * (-dy) - sn * dx > 0.0) == left
            own[unt] = 1 if mine else 0
            nt += fresh
            if mine:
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


#: The parts of :func:`side_scans`'s work per scan, as ``parts`` counts them.
PARTS = ("wait for the map", "trace", "p(o)", "ratios", "wait for the ratios", "order",
         "fold", "merge", "zone")


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _lap(parts, me, i, t0):
    """``parts[me, i] += now - t0`` (time-stamp counter cycles); returns now."""
    t = cycle_counter()
    parts[me, i] += t - t0
    return t


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _left(li, rowof, colof, wr0, wc0, u0, v0, cs, sn):
    """Whether window cell ``li``'s centre lies left of the heading line."""
    uli = np.uintp(li)
    dx = (colof[uli] + wc0) + 0.5 - u0
    dy = (rowof[uli] + wr0) + 0.5 - v0
    # world offset (dx, -dy): cross product of the heading with it
    return cs * (-dy) - sn * dx > 0.0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _await(sync, cell, target, my_flag, timeout, clk, waited):
    """Wait until ``sync[cell] >= target`` (acquire); False on an abort. The
    CPU time spent waiting goes into ``waited[0]`` (ns)."""
    if load_acquire(sync, cell) >= target:
        return True
    t0 = thread_cpu_ns(clk)
    spins = 0
    ok = True
    while True:
        v = load_acquire(sync, cell)
        if v >= target:
            break
        if load_acquire(sync, _ABORT) != 0:
            ok = False
            break
        if spins < _SPINS:
            spin_pause()
            spins += 1
        else:
            fetch_add(sync, my_flag, 1)
            if load_acquire(sync, cell) == v and load_acquire(sync, _ABORT) == 0:
                futex_wait(sync, cell, v, timeout)
            fetch_add(sync, my_flag, -1)
    waited[0] += thread_cpu_ns(clk) - t0
    return ok


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _publish(sync, cell, other_flag):
    """``sync[cell] += 1`` (release), waking the other thread if it sleeps."""
    fetch_add(sync, cell, 1)
    if load_acquire(sync, other_flag) != 0:
        futex_wake(sync, cell)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _sort_by_count(order_in, nret, n_of, n_top, n_count, order):
    """Stable counting sort of ``order_in[:nret]`` by ``n_of`` into ``order``
    (as :func:`.scan._weigh_scan` orders its return beams)."""
    for v in range(n_top + 1):
        n_count[v] = 0
    for i in range(nret):
        n_count[n_of[order_in[i]]] += 1
    start = 0
    for v in range(n_top + 1):
        c = n_count[v]
        n_count[v] = start
        start += c
    for i in range(nret):
        b = order_in[i]
        v = n_of[b]
        order[n_count[v]] = b
        n_count[v] += 1


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def side_scans(me_lo, me_hi, log_odds, counts, cell, ref_x, ref_y, d_row, d_col, sensor_x, sensor_y,
               sensor_cos, sensor_sin, idx, beam_cos, beam_sin, z_cm, kind, sig_a, sig_b, sig_c,
               extent, alpha, r_max, lo, hi, half, rz, s0, bn, bli, br, rat, bnz, gns,
               rowof, colof, marks, tls, tgs, ps, prods, locs, towns, tmp_es, tmp_gs, tmp_bitss,
               zstates, zls, zprods, zlocs, zcnts, nts, sync, timeout, clks, waited, boxes, parts):
    """The shares of threads ``me_lo`` to ``me_hi - 1`` (0: left, 1: right)
    of scans ``idx``: one thread's, or both in turn (the waits then pass at
    once).

    ``bn``, ``bli``, ``br``, ``rat``, ``bnz`` (thread, parity, beam[, cell]):
    each thread's beams (cells, window index, centre distance, ratio, zone
    cells) of the scans of even and odd ``k``; ``gns`` (thread, beam):
    scratch for the scan's beam lengths; ``rowof``/``colof``: window index
    to window row and column. The arrays of one row per thread are its own:
    the window's (``prods`` and ``zprods`` all ones, ``locs``, ``marks``,
    ``zstates``, ``zlocs``, ``zcnts`` all zero between calls), the touched
    list (``tls``, ``tgs``; ``towns``: 1 where this thread writes the cell)
    and ``nts`` its length, ``clks`` and ``waited`` (ns of CPU time spent
    waiting), ``boxes`` (row0, row1, col0, col1, inclusive: grows to hold
    the cells of its beams) and ``parts`` (time-stamp counter cycles per
    part, :data:`PARTS`). ``rz`` is the zone radius (cm), ``s0``
    :func:`straddle_limit`. Returns False on an abort."""
    nrows, ncols = log_odds.shape
    lo_flat = log_odds.reshape(-1)
    counts_flat = counts.reshape(-1)
    wsize = 2 * half + 1
    nscan = idx.shape[0]
    nbeam = z_cm.shape[1]
    m = bli.shape[3]
    inv_cell = 1.0 / cell
    ratio, order, order_in, n_count, b4, n4, z4, sig4, g4, h4, pd4, u4, e4, out4, bits4 = _weigh_scratch(m, nbeam)
    zz4 = np.empty(4, np.int64)
    rr4 = np.empty(4, np.int64)
    for k in range(nscan):
        s = idx[k]
        q = k & 1
        u0 = (sensor_x[s] - ref_x) * inv_cell + 0.5
        v0 = (ref_y - sensor_y[s]) * inv_cell + 0.5
        wr0 = int(math.floor(v0)) - half
        wc0 = int(math.floor(u0)) - half
        cs = sensor_cos[s]
        sn = sensor_sin[s]
        row = s if beam_cos.shape[0] > 1 else 0
        bc = beam_cos[row]
        bs = beam_sin[row]
        kr = kind[s]
        zr = z_cm[s]
        for me in range(me_lo, me_hi):
            t_start = cycle_counter()
            other = 1 - me
            my_flag = _SLEEPS + 8 * me
            other_flag = _SLEEPS + 8 * other
            mark = marks[me]
            tl = tls[me]
            tg = tgs[me]
            p = ps[me]
            prod = prods[me]
            loc = locs[me]
            town = towns[me]
            tmp_e = tmp_es[me]
            tmp_g = tmp_gs[me]
            tmp_bits = tmp_bitss[me]
            clk = clks[me]
            wt = waited[me:]
            my_n = bn[me, q]
            my_li = bli[me, q]
            my_r = br[me, q]
            my_rat = rat[me, q]
            my_nz = bnz[me, q]
            box = boxes[me]
            # 1. the map (and the counts) as the other thread left them after scan k - 1
            if not _await(sync, _WRITTEN + 8 * other, k, my_flag, timeout, clk, wt):
                return False
            t_start = _lap(parts, me, 0, t_start)
            # 2. this thread's beams traced (its rows of two scans ago are read)
            nt = 0
            for b in range(nbeam):
                my_n[b] = 0
                my_nz[b] = 0
                kb = kr[b]
                if kb == BEAM_SKIP:
                    continue
                if me == 0:
                    if not bs[b] > -s0:
                        continue
                elif not bs[b] < s0:
                    continue
                wx = cs * bc[b] - sn * bs[b]
                wy = sn * bc[b] + cs * bs[b]
                if kb == BEAM_RETURN:
                    z = zr[b]
                    sigma = (sig_a * z + sig_b) * z + sig_c
                    t_end = z + extent * sigma
                    if t_end > r_max:
                        t_end = r_max
                else:
                    t_end = r_max
                n, nt, i0, j0, i1, j1, unsorted = _trace_own(
                    u0, v0, wx, -wy, t_end, cell, r_max, -d_row, nrows - d_row, -d_col, ncols - d_col,
                    wr0, wc0, wsize, ncols, b, my_li, my_r, mark, tl, tg, nt, counts_flat, rz, cs, sn,
                    me == 0, town)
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
                    _sort_row_by_distance(my_li[b], my_r[b], n)
                my_n[b] = n
                c = 0
                while c < n and my_r[b, c] < rz:
                    c += 1
                my_nz[b] = c
            nts[me] = nt
            t_start = _lap(parts, me, 1, t_start)
            # 3. p(o) of this thread's cells before the scan
            for t in range(nt):
                tmp_e[t] = -lo_flat[np.uintp(tg[t])]
            exp_array(tmp_e, nt, tmp_g, tmp_bits)
            for t in range(nt):
                li = np.uintp(tl[t])
                p[li] = 1.0 / (1.0 + tmp_g[t])
                mark[li] = 0
            t_start = _lap(parts, me, 2, t_start)
            # 4. the ratios of this thread's beams, grouped among themselves
            nret = 0
            n_top = 0
            for b in range(nbeam):
                n = my_n[b]
                if n == 0:
                    continue
                if kr[b] == BEAM_RETURN:
                    order_in[nret] = b
                    nret += 1
                    n_top = max(n_top, n)
                else:
                    no_return_ratios(my_r[b], p, my_li[b], n, alpha, r_max, my_rat[b])
            _sort_by_count(order_in, nret, my_n, n_top, n_count, order)
            for grp in range(0, nret, 4):
                for l in range(4):
                    if grp + l < nret:
                        b = order[grp + l]
                        z = zr[b]
                        b4[l] = b
                        n4[l] = my_n[b]
                        z4[l] = z
                        sig4[l] = (sig_a * z + sig_b) * z + sig_c
                    else:
                        b4[l] = order[grp]
                        n4[l] = 0
                        z4[l] = 1.0
                        sig4[l] = 1.0
                eq12_ratios(my_r, my_li, p, b4, n4, z4, sig4, alpha, r_max,
                            g4, h4, pd4, u4, e4, bits4, out4, False, prod, loc)
                for l in range(4):
                    if grp + l < nret:
                        rrow = my_rat[b4[l]]
                        for j in range(n4[l]):
                            rrow[j] = out4[j, l]
            t_start = _lap(parts, me, 3, t_start)
            _publish(sync, _RATIOS + 8 * me, other_flag)
        for me in range(me_lo, me_hi):
            t_start = cycle_counter()
            other = 1 - me
            my_flag = _SLEEPS + 8 * me
            other_flag = _SLEEPS + 8 * other
            mark = marks[me]
            tl = tls[me]
            tg = tgs[me]
            p = ps[me]
            prod = prods[me]
            loc = locs[me]
            town = towns[me]
            tmp_e = tmp_es[me]
            tmp_g = tmp_gs[me]
            tmp_bits = tmp_bitss[me]
            clk = clks[me]
            wt = waited[me:]
            my_n = bn[me, q]
            my_li = bli[me, q]
            my_r = br[me, q]
            my_rat = rat[me, q]
            my_nz = bnz[me, q]
            gn = gns[me]
            nt = nts[me]
            zstate = zstates[me]
            zl = zls[me]
            zprod = zprods[me]
            zloc = zlocs[me]
            zcnt = zcnts[me]
            # 5. the other's ratios (and so its reads of the map before scan k)
            if not _await(sync, _RATIOS + 8 * other, k + 1, my_flag, timeout, clk, wt):
                return False
            t_start = _lap(parts, me, 4, t_start)
            # the one-thread order of the return beams, from both threads' lengths
            n_l = bn[0, q]
            n_r = bn[1, q]
            gret = 0
            gtop = 0
            for b in range(nbeam):
                gn[b] = n_l[b] if bs[b] > -s0 else n_r[b]
                if kr[b] == BEAM_RETURN and gn[b] > 0:
                    order_in[gret] = b
                    gret += 1
                    gtop = max(gtop, gn[b])
            _sort_by_count(order_in, gret, gn, gtop, n_count, order)
            t_start = _lap(parts, me, 5, t_start)
            # 6. this thread's cells outside the zone: its beams folded in that order
            for b in range(nbeam):
                n = my_n[b]
                if n == 0 or kr[b] == BEAM_RETURN:
                    continue
                lrow = my_li[b]
                rrow = my_rat[b]
                for j in range(my_nz[b], n):
                    li = lrow[j]
                    _fold_ratio(li, rrow[j], prod, loc)
            for grp in range(0, gret, 4):
                nmax = 0
                j0 = n_top + 1
                for l in range(4):
                    n4[l] = 0
                    zz4[l] = 0
                    if grp + l < gret:
                        b = order[grp + l]
                        b4[l] = b
                        n4[l] = my_n[b]
                        zz4[l] = my_nz[b]
                        if my_n[b] > 0:
                            nmax = max(nmax, my_n[b])
                            j0 = min(j0, my_nz[b])
                for j in range(j0, nmax):
                    for l in range(4):
                        if j < n4[l] and j >= zz4[l]:
                            li = my_li[b4[l], j]
                            _fold_ratio(li, my_rat[b4[l], j], prod, loc)
            t_start = _lap(parts, me, 6, t_start)
            # ... written where they lie on this thread's side
            nk = 0
            for t in range(nt):
                li = tl[t]
                uli = np.uintp(li)
                if town[t] != 0:
                    tl[nk] = li
                    tg[nk] = tg[t]
                    tmp_e[nk] = prod[uli]
                    nk += 1
                else:
                    loc[uli] = 0.0
                    prod[uli] = 1.0
            log_array(tmp_e, nk, tmp_g, tmp_bits)
            for t in range(nk):
                li = np.uintp(tl[t])
                gi = np.uintp(tg[t])
                ev = loc[li] + tmp_g[t]
                loc[li] = 0.0
                prod[li] = 1.0
                lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
            t_start = _lap(parts, me, 7, t_start)
            # 7. the zone's cells of this side, from both threads' rows
            nzl = 0
            for b in range(nbeam):
                if kr[b] != BEAM_NO_RETURN:
                    continue
                rt = 0 if bs[b] > -s0 else 1
                lrow = bli[rt, q, b]
                rrow = rat[rt, q, b]
                for j in range(bnz[rt, q, b]):
                    li = lrow[j]
                    uli = np.uintp(li)
                    st = zstate[uli]
                    if st == 0:
                        st = 1 if _left(li, rowof, colof, wr0, wc0, u0, v0, cs, sn) == (me == 0) else 2
                        zstate[uli] = st
                        zl[nzl] = li
                        nzl += 1
                    if st == 1:
                        _fold_ratio(li, rrow[j], zprod, zloc)
                        zcnt[uli] += 1
            for grp in range(0, gret, 4):
                nmax = 0
                for l in range(4):
                    zz4[l] = 0
                    if grp + l < gret:
                        b = order[grp + l]
                        rt = 0 if bs[b] > -s0 else 1
                        b4[l] = b
                        rr4[l] = rt
                        zz4[l] = bnz[rt, q, b]
                        nmax = max(nmax, zz4[l])
                for j in range(nmax):
                    for l in range(4):
                        if j < zz4[l]:
                            li = bli[rr4[l], q, b4[l], j]
                            uli = np.uintp(li)
                            st = zstate[uli]
                            if st == 0:
                                st = 1 if _left(li, rowof, colof, wr0, wc0, u0, v0, cs, sn) == (me == 0) else 2
                                zstate[uli] = st
                                zl[nzl] = li
                                nzl += 1
                            if st == 1:
                                _fold_ratio(li, rat[rr4[l], q, b4[l], j], zprod, zloc)
                                zcnt[uli] += 1
            nk = 0
            for i in range(nzl):
                li = zl[i]
                uli = np.uintp(li)
                if zstate[uli] == 1:
                    zl[nk] = li
                    tmp_e[nk] = zprod[uli]
                    nk += 1
                zstate[uli] = 0
            log_array(tmp_e, nk, tmp_g, tmp_bits)
            for i in range(nk):
                uli = np.uintp(zl[i])
                gi = np.uintp((rowof[uli] + wr0 + d_row) * ncols + colof[uli] + wc0 + d_col)
                ev = zloc[uli] + tmp_g[i]
                zloc[uli] = 0.0
                zprod[uli] = 1.0
                lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
                c = np.int64(counts_flat[gi]) + zcnt[uli]
                zcnt[uli] = 0
                counts_flat[gi] = min(c, 4294967295)
            t_start = _lap(parts, me, 8, t_start)
            _publish(sync, _WRITTEN + 8 * me, other_flag)
    return True


class _Scratch:
    """Both threads' window-sized scratch, one row each (see :func:`side_scans`)."""

    __slots__ = ("mark", "tl", "tg", "p", "prod", "loc", "own", "tmp_e", "tmp_g", "tmp_bits",
                 "zstate", "zl", "zprod", "zloc", "zcnt", "nts", "clk", "waited", "box", "parts")

    def __init__(self, w2: int):
        self.mark = np.zeros((2, w2), dtype=np.uint8)
        # +1: the branch-free append writes one slot past the list
        self.tl = np.zeros((2, w2 + 1), dtype=np.int64)
        self.tg = np.zeros((2, w2 + 1), dtype=np.int64)
        self.p = np.zeros((2, w2), dtype=np.float64)
        self.prod = np.ones((2, w2), dtype=np.float64)
        self.loc = np.zeros((2, w2), dtype=np.float64)
        self.own = np.zeros((2, w2 + 1), dtype=np.uint8)
        self.tmp_e = np.zeros((2, w2), dtype=np.float64)
        self.tmp_g = np.zeros((2, w2), dtype=np.float64)
        self.tmp_bits = np.zeros((2, w2), dtype=np.int64)
        self.zstate = np.zeros((2, w2), dtype=np.uint8)
        self.zl = np.zeros((2, w2), dtype=np.int64)
        self.zprod = np.ones((2, w2), dtype=np.float64)
        self.zloc = np.zeros((2, w2), dtype=np.float64)
        self.zcnt = np.zeros((2, w2), dtype=np.int64)
        self.nts = np.zeros(2, dtype=np.int64)
        self.clk = np.zeros((2, 2), dtype=np.int64)
        self.waited = np.zeros(2, dtype=np.int64)
        self.box = np.zeros((2, 4), dtype=np.int64)
        self.parts = np.zeros((2, len(PARTS)), dtype=np.int64)

    def args(self):
        return (self.mark, self.tl, self.tg, self.p, self.prod, self.loc, self.own, self.tmp_e,
                self.tmp_g, self.tmp_bits, self.zstate, self.zl, self.zprod, self.zloc, self.zcnt,
                self.nts)

    def reset(self) -> None:
        """The invariants after an aborted call (the scratch as new)."""
        self.mark.fill(0)
        self.prod.fill(1.0)
        self.loc.fill(0.0)
        self.zstate.fill(0)
        self.zprod.fill(1.0)
        self.zloc.fill(0.0)
        self.zcnt.fill(0)


class SideThreads:
    """:func:`~irmap_gui.core.kernels.workspace.map_scans` (``bayes``) on two
    threads, each scan's cells split by the side of its heading line
    (:func:`side_scans`): this thread takes the left side, a worker the
    right. Same interface as :class:`.pipelined.TwoThreads`.

    The worker is started on first use and ends with the object (or
    :meth:`close`)."""

    #: Runs of fewer active scans go to one thread.
    k_scans = 2

    def __init__(self, n_beams: int, m_cells: int, window_cells: int, zone_cells: float = ZONE_CELLS):
        import platform
        import sys

        if sys.platform != "linux" or platform.machine().lower() not in ("x86_64", "amd64"):
            # kernels/sync.py calls the futex and clock_gettime system calls by their x86-64 numbers
            raise RuntimeError("Mapper(threads=2, split='side') needs Linux on x86-64; "
                               f"this is {sys.platform} on {platform.machine()} (use split='trace')")
        w = int(window_cells)
        self.zone_cells = float(zone_cells)
        self.s0 = straddle_limit(zone_cells)
        shape = (2, 2, n_beams)
        # zeros: pages untouched by short beams are never made resident
        self._bn = np.zeros(shape, dtype=np.int64)
        self._bnz = np.zeros(shape, dtype=np.int64)
        self._bli = np.zeros(shape + (m_cells,), dtype=np.int64)
        self._br = np.zeros(shape + (m_cells,), dtype=np.float64)
        self._rat = np.zeros(shape + (m_cells,), dtype=np.float64)
        self._gn = np.zeros((2, n_beams), dtype=np.int64)
        li = np.arange(w * w, dtype=np.int64)
        self._rowof = li // w
        self._colof = li % w
        self._own = _Scratch(w * w)
        self._sync = np.zeros(40, dtype=np.int64)
        # a sleeping thread wakes at least this often (s, ns) to look for an abort
        self._timeout = np.array([0, 1_000_000], dtype=np.int64)
        self._pool = None
        #: True: both threads' shares run in turn in the calling thread (the
        #: same map; each share's CPU time measured without the other's
        #: interference, for :attr:`last_cpu`)
        self.serial = False
        #: CPU seconds of the last :meth:`map` in this thread and in the
        #: worker, outside their waits
        self.last_cpu = (0.0, 0.0)
        #: and the CPU seconds each spent waiting for the other
        self.last_wait = (0.0, 0.0)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def _run(self, me_lo, me_hi, args):
        """:func:`side_scans` for threads ``me_lo`` to ``me_hi - 1`` (both: in
        turn, in this thread)."""
        own = self._own
        return side_scans(me_lo, me_hi, *args[0], self._gn, self._rowof, self._colof, *own.args(),
                          self._sync, self._timeout, own.clk, own.waited, own.box, own.parts)

    def map(self, log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws) -> None:
        """As :func:`~irmap_gui.core.kernels.workspace.map_scans` for ``bayes``:
        the same map, counts, local map, ``ws.state`` and ``ws.region_out``."""
        import concurrent.futures
        import time

        from irmap_gui.core.kernels.workspace import map_scans

        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="irmap-side")
        cell, ref_x, ref_y, d_row, d_col = lattice
        sx, sy, sc, ss = sensor
        md = model
        # the previous call's local map goes first, as the one-thread kernel clears it
        nt = int(ws.state[0])
        ws.local[ws.touched_list[:nt]] = 0.0
        ws.touched[ws.touched_list[:nt]] = 0
        ws.state[0] = 0
        idx = np.flatnonzero(active).astype(np.int64)
        if idx.shape[0] == 0:
            map_scans(log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws)
            return
        head = idx[:-1]
        H, W = log_odds.shape
        own = self._own
        own.box[:] = (H, -1, W, -1)
        own.waited[:] = 0
        own.parts[:] = 0
        sync = self._sync
        sync[:] = 0
        args = ((log_odds, counts, cell, ref_x, ref_y, d_row, d_col, sx, sy, sc, ss, head, beam_cos,
                 beam_sin, z_cm, kind, md.sig_a, md.sig_b, md.sig_c, md.extent, md.alpha, md.r_max,
                 md.lo, md.hi, md.half, self.zone_cells * cell, self.s0, self._bn, self._bli, self._br,
                 self._rat, self._bnz),)
        worker_cpu = [0.0]

        def work():
            c0 = time.thread_time()
            try:
                self._run(1, 2, args)
            except BaseException:
                sync[_ABORT] = 1
                raise
            finally:
                worker_cpu[0] = time.thread_time() - c0

        if self.serial:
            c0 = time.thread_time()
            done = self._run(0, 2, args)
            cpu = time.thread_time() - c0
            tsc = own.parts.sum(axis=1)
            share = tsc / max(1, int(tsc.sum()))
            self.last_cpu = (cpu * float(share[0]), cpu * float(share[1]))
            self.last_wait = (0.0, 0.0)
            self._finish(log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws, idx)
            return
        fut = self._pool.submit(work)
        c0 = time.thread_time()
        try:
            done = self._run(0, 1, args)
        except BaseException:
            sync[_ABORT] = 1
            raise
        finally:
            # never leave the worker writing while the caller goes on
            # (a sleeping thread sees the abort within its timeout)
            concurrent.futures.wait([fut])
            if sync[_ABORT]:
                own.reset()
        fut.result()  # the worker's error, if any
        if not done:
            raise RuntimeError("the two mapping threads stopped early")
        self._finish(log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws, idx)
        main_cpu = time.thread_time() - c0
        w0, w1 = (float(w) * 1e-9 for w in own.waited)
        self.last_cpu = (max(main_cpu - w0, 0.0), max(worker_cpu[0] - w1, 0.0))
        self.last_wait = (w0, w1)

    def _finish(self, log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws, idx):
        """The last scan on this thread (its local map stays, as one thread
        leaves it), the counters and the changed box."""
        from irmap_gui.core.kernels.workspace import map_scans

        own = self._own
        last = np.zeros(active.shape[0], dtype=np.bool_)
        last[idx[-1]] = True
        map_scans(log_odds, counts, lattice, sensor, last, beam_cos, beam_sin, z_cm, kind, model, ws)
        ws.state[6] = idx.shape[0]
        b = own.box
        r0, r1, c0_, c1 = int(b[:, 0].min()), int(b[:, 1].max()), int(b[:, 2].min()), int(b[:, 3].max())
        r = ws.region_out
        if r[1] > r[0]:
            r0, r1, c0_, c1 = min(r0, int(r[0])), max(r1, int(r[1]) - 1), min(c0_, int(r[2])), max(c1, int(r[3]) - 1)
        ws.region_out[:] = (r0, r1 + 1, c0_, c1 + 1) if r1 >= r0 else (0, 0, 0, 0)
