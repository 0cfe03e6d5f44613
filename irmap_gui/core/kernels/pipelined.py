"""The ``bayes`` scan kernel on two cores, the one-thread map bit for bit.

A scan's geometry (:func:`.scan._trace_scan`: its beams' cells, distances
and order, its touched cells, the counts and the changed box) reads nothing
of the map's log-odds. Eq. 12 does, but each beam reads only the map as it
was before the scan (p(o) of its cells, computed once per scan), so the
beams of a scan are independent until their ratios are multiplied into the
cells. Two compiled loops share the work, each in its own thread for the
whole batch of scans:

- :func:`worker_loop` traces the next scans ahead (up to :func:`ring_slots`) into
  a ring of slots, with their returns grouped four by four as
  :func:`.scan._weigh_scan` groups them;
- :func:`merge_loop` takes the scans in order: p(o) from the map as the scans
  before left it, then publishes the scan's groups; both loops take groups
  from a shared counter and run eq. 12 (:func:`.eq12.eq12_ratios`, the same
  compiled function as one thread) into one row of ratios per group; once
  all are done, this loop alone folds the ratios into each cell in the order
  one thread folds them (the no-return beams, then group by group, cell by
  cell, lane by lane), takes the logs and merges.

So every ratio is the one-thread ratio and every product is formed in the
one-thread order: the same map bit for bit (``tests/core/test_two_threads.py``).
The loops hand over through a few int64 cells (:mod:`.sync`: acquire and
release, an atomic counter), a fraction of a microsecond on two free cores,
and neither waits for the other while it has work of its own: the worker
helps with eq. 12 whenever a scan is published and traces otherwise; the
merging loop does the groups nobody else took.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.kernels.codes import BEAM_RETURN
from irmap_gui.core.kernels.eq12 import _fold_ratio, no_return_ratios
from irmap_gui.core.kernels.eq12_rows import eq12_rows
from irmap_gui.core.kernels.fastmath import exp_array, log_array
from irmap_gui.core.kernels.scan import _trace_scan
from irmap_gui.core.kernels.sync import fetch_add, futex_wait, futex_wake, load_acquire, spin_pause, store_release

def ring_slots(n_beams: int, m_cells: int) -> int:
    """Traced scans the worker may run ahead by: as many as 2^19 beam-cell
    slots hold (a busy machine may stop either thread for a while; the
    other goes on), 4 to 64."""
    return int(min(64, max(4, (1 << 19) // max(1, n_beams * m_cells))))


# cells of the shared ``sync`` array, a cache line apart
_TRACED = 0     # scans traced so far (worker)
_MERGED = 8     # scans merged so far (merging loop)
_GROUP = 16     # published scan << _SHIFT | next group to take
_DONE = 24      # groups of the published scan whose ratios are written
_ABORT = 32     # nonzero: stop (an error in the other thread)
_M_SLEEPS = 40  # the merging loop may be asleep (on _TRACED or _DONE)
_W_SLEEPS = 48  # the worker may be asleep (on _EVENT)
_EVENT = 56     # bumped at each publish and merge: the worker's wake-up
_SHIFT = 20
_MASK = (1 << _SHIFT) - 1
#: Spins (some 20-40 us) before a waiting loop sleeps until the cell changes.
_SPINS = 2000
#: The worker's, which waits for the next scan to help with (some 1-2 ms).
_SPINS_WORKER = 50000


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _wait(sync, cell, seen, flag, spins, timeout, limit):
    """One round of waiting while ``sync[cell]`` is ``seen``: a ``pause``,
    or after :data:`_SPINS` rounds a sleep until it changes (``flag`` says
    so to the thread that changes it; at most ``timeout``, so an abort is
    seen). Returns the new spin count."""
    if spins < limit:
        spin_pause()
        return spins + 1
    fetch_add(sync, flag, 1)
    if load_acquire(sync, cell) == seen and load_acquire(sync, _ABORT) == 0:
        futex_wait(sync, cell, seen, timeout)
    fetch_add(sync, flag, -1)
    return 0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _bump(sync, cell, flag):
    """``sync[cell] += 1``, waking the thread that ``flag`` says may sleep on it."""
    fetch_add(sync, cell, 1)
    if load_acquire(sync, flag) != 0:
        futex_wake(sync, cell)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
def _eq12_group(slot, grp, gr_row, gn4, gz4, gs4, r_rows, p_rows, alpha, r_max,
                g, h, pd, u, e, bits, ratios):
    """Eq. 12's ratios of group ``grp`` of the scan in ``slot`` into its
    rows of ``ratios`` (nothing folded)."""
    eq12_rows(r_rows[slot], p_rows, gr_row[slot, grp], gn4[slot, grp], gz4[slot, grp],
              gs4[slot, grp], alpha, r_max, g, h, pd, u, e, bits, ratios)


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def worker_loop(counts, cell, ref_x, ref_y, d_row, d_col, sensor_x, sensor_y, sensor_cos, sensor_sin,
                idx, beam_cos, beam_sin, z_cm, kind, sig_a, sig_b, sig_c, extent, alpha, r_max, half,
                mask, beam_n, beam_li, beam_r, t_li, t_gi, nts, nr_n, nr_r, nr_li, nnr, r_rows, li_rows,
                gr_row, gn4, gz4, gs4, ngr, order, order_in, n_count, p_rows, g, h, pd, u, e, bits,
                ratios, sync, timeout, box):
    """The worker's loop over scans ``idx``: eq. 12 of a published scan's
    groups whenever there are some left, otherwise the geometry of the next
    scan into its slot (``j % ring``: ``beam_*``, ``t_li``/``t_gi``/``nts``
    the touched cells, ``gb4``/``gn4``/``gz4``/``gs4``/``ngr`` its groups),
    ``mask`` marking its cells while it is traced, the counts into
    ``counts``, the cells' box into ``box`` (inclusive). Ends when every scan
    is merged (or on ``sync[_ABORT]``)."""
    nrows, ncols = counts.shape
    counts_flat = counts.reshape(-1)
    wsize = 2 * half + 1
    inv_cell = 1.0 / cell
    nbeam = beam_cos.shape[0]
    n = idx.shape[0]
    ring = nts.shape[0]
    j = 0
    spins = 0
    burst = True
    while True:
        if load_acquire(sync, _ABORT) != 0:
            return
        event = load_acquire(sync, _EVENT)
        # a group to take: the published scan is the one being merged (a
        # stale counter names a merged scan, whose slot may hold a newer one)
        merged = load_acquire(sync, _MERGED)
        v = load_acquire(sync, _GROUP)
        if (v >> _SHIFT) == merged and (v & _MASK) < ngr[merged % ring]:
            v = fetch_add(sync, _GROUP, 1)
            grp = v & _MASK
            slot = (v >> _SHIFT) % ring
            if grp < ngr[slot]:
                _eq12_group(slot, grp, gr_row, gn4, gz4, gs4, r_rows, p_rows, alpha, r_max,
                            g, h, pd, u, e, bits, ratios)
                _bump(sync, _DONE, _M_SLEEPS)
            spins = 0
            continue
        # trace in bursts, from half empty to full: between them the worker
        # is free to help with every scan from its start
        ahead = j - merged
        if ahead <= ring // 2:
            burst = True
        if j < n and burst and ahead < ring:
            slot = j % ring
            s = idx[j]
            u0 = (sensor_x[s] - ref_x) * inv_cell + 0.5
            v0 = (ref_y - sensor_y[s]) * inv_cell + 0.5
            wr0 = int(math.floor(v0)) - half
            wc0 = int(math.floor(u0)) - half
            lis = t_li[slot]
            kind_row = kind[s]
            z_row = z_cm[s]
            b_n = beam_n
            nt = _trace_scan(u0, v0, sensor_cos[s], sensor_sin[s], beam_cos, beam_sin, z_row, kind_row,
                             sig_a, sig_b, sig_c, extent, r_max, cell, d_row, d_col, nrows, ncols,
                             wr0, wc0, wsize, b_n, beam_li, beam_r, mask, lis, t_gi[slot],
                             counts_flat, box)
            nts[slot] = nt
            for t in range(nt):
                mask[np.uintp(lis[t])] = 0
            # the returns grouped as _weigh_scan groups them: a stable
            # counting sort by cell count, four at a time
            # the beams without a return packed one after the other, in beam order
            nret = 0
            n_top = 0
            k_nr = 0
            off = 0
            for b in range(nbeam):
                nb = b_n[b]
                if nb == 0:
                    continue
                if kind_row[b] == BEAM_RETURN:
                    order_in[nret] = b
                    nret += 1
                    n_top = max(n_top, nb)
                else:
                    nr_n[slot, k_nr] = nb
                    k_nr += 1
                    for c in range(nb):
                        nr_r[slot, off + c] = beam_r[b, c]
                        nr_li[slot, off + c] = beam_li[b, c]
                    off += nb
            nnr[slot] = k_nr
            for c in range(n_top + 1):
                n_count[c] = 0
            for i in range(nret):
                n_count[b_n[order_in[i]]] += 1
            start = 0
            for c in range(n_top + 1):
                cnt = n_count[c]
                n_count[c] = start
                start += cnt
            for i in range(nret):
                b = order_in[i]
                c = b_n[b]
                order[n_count[c]] = b
                n_count[c] += 1
            # each group's four beams laid out lane by lane, one after the other
            ng = 0
            row = 0
            rr = r_rows[slot]
            lr = li_rows[slot]
            for grp in range(0, nret, 4):
                nmax = 0
                for l in range(4):
                    if grp + l < nret:
                        b = order[grp + l]
                        z = z_row[b]
                        nb = b_n[b]
                        gn4[slot, ng, l] = nb
                        gz4[slot, ng, l] = z
                        gs4[slot, ng, l] = (sig_a * z + sig_b) * z + sig_c
                        nmax = max(nmax, nb)
                        for c in range(nb):
                            rr[np.uintp(row + c), l] = beam_r[b, c]
                            lr[np.uintp(row + c), l] = beam_li[b, c]
                    else:
                        gn4[slot, ng, l] = 0
                        gz4[slot, ng, l] = 1.0
                        gs4[slot, ng, l] = 1.0
                gr_row[slot, ng] = row
                row += nmax
                ng += 1
            ngr[slot] = ng
            j += 1
            if j - merged >= ring:
                burst = False
            _bump(sync, _TRACED, _M_SLEEPS)
            spins = 0
            continue
        if merged >= n:
            return
        spins = _wait(sync, _EVENT, event, _W_SLEEPS, spins, timeout, _SPINS_WORKER)



@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def merge_loop(log_odds, cell, ref_x, ref_y, d_row, d_col, sensor_x, sensor_y, idx,
               alpha, r_max, lo, hi, half, t_li, t_gi, nts, nr_n, nr_r, nr_li, nnr, r_rows, li_rows,
               gr_row, gn4, gz4, gs4, ngr, local, p_cache, p_rows, product, tmp_e, tmp_g, tmp_bits, ratio,
               g, h, pd, u, e, bits, ratios, touched_list, state, sync, timeout):
    """The scans ``idx`` in order, each once :func:`worker_loop` has traced
    it: p(o) from the map before it, its groups published and eq. 12 run on
    those the worker does not take, the ratios folded in the one-thread
    order, eq. 7. The last scan's local map stays in ``local``, and
    ``touched_list``/``state`` say where, as the one-thread kernel leaves
    them. Returns the scans merged (fewer on ``sync[_ABORT]``)."""
    lo_flat = log_odds.reshape(-1)
    n = idx.shape[0]
    ring = nts.shape[0]
    for j in range(n):
        slot = j % ring
        spins = 0
        while True:
            traced = load_acquire(sync, _TRACED)
            if traced > j:
                break
            if load_acquire(sync, _ABORT) != 0:
                return j
            spins = _wait(sync, _TRACED, traced, _M_SLEEPS, spins, timeout, _SPINS)

        nt = nts[slot]
        lis = t_li[slot]
        gis = t_gi[slot]
        keep = j == n - 1
        # p(o) of every touched cell from the map before the scan, once
        for t in range(nt):
            tmp_e[t] = -lo_flat[np.uintp(gis[t])]
        exp_array(tmp_e, nt, tmp_g, tmp_bits)
        for t in range(nt):
            li = np.uintp(lis[t])
            p_cache[li] = 1.0 / (1.0 + tmp_g[t])
            product[li] = 1.0
        ng = ngr[slot]
        # and laid out as the groups' cells are, so that the worker reads a stream
        lr = li_rows[slot]
        rows = 0
        if ng > 0:
            n4 = gn4[slot, ng - 1]
            rows = gr_row[slot, ng - 1] + max(max(n4[0], n4[1]), max(n4[2], n4[3]))
        for rk in range(rows):
            for l in range(4):
                p_rows[rk, l] = p_cache[np.uintp(lr[rk, l])]
        store_release(sync, _DONE, 0)
        store_release(sync, _GROUP, j << _SHIFT)
        _bump(sync, _EVENT, _W_SLEEPS)
        # the beams without a return are folded first, in beam order
        off = 0
        for i in range(nnr[slot]):
            nb = nr_n[slot, i]
            b_li = nr_li[slot, off:off + nb]
            no_return_ratios(nr_r[slot, off:off + nb], p_cache, b_li, nb, alpha, r_max, ratio)
            for k in range(nb):
                _fold_ratio(b_li[k], ratio[k], product, local)
            off += nb
        while True:
            grp = fetch_add(sync, _GROUP, 1) & _MASK
            if grp >= ng:
                break
            _eq12_group(slot, grp, gr_row, gn4, gz4, gs4, r_rows, p_rows, alpha, r_max,
                        g, h, pd, u, e, bits, ratios)
            fetch_add(sync, _DONE, 1)
        spins = 0
        while True:
            done = load_acquire(sync, _DONE)
            if done >= ng:
                break
            if load_acquire(sync, _ABORT) != 0:
                return j
            spins = _wait(sync, _DONE, done, _M_SLEEPS, spins, timeout, _SPINS)
        # the ratios folded as eq12_ratios folds them: cell by cell, lane by lane
        for grp in range(ng):
            n4 = gn4[slot, grp]
            row = gr_row[slot, grp]
            nmax = max(max(n4[0], n4[1]), max(n4[2], n4[3]))
            for k in range(nmax):
                rk = np.uintp(row + k)
                for l in range(4):
                    if k < n4[l]:
                        _fold_ratio(lr[rk, l], ratios[rk, l], product, local)
        # the log of each cell's product (in [1e-280, 1e280]), vectorised
        for t in range(nt):
            tmp_e[t] = product[np.uintp(lis[t])]
        log_array(tmp_e, nt, tmp_g, tmp_bits)
        # eq. 7: add the local map to the global one, clamp
        if keep:
            for t in range(nt):
                li = np.uintp(lis[t])
                gi = np.uintp(gis[t])
                ev = local[li] + tmp_g[t]
                local[li] = ev
                lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
        else:
            for t in range(nt):
                li = np.uintp(lis[t])
                gi = np.uintp(gis[t])
                ev = local[li] + tmp_g[t]
                local[li] = 0.0
                lo_flat[gi] = min(max(lo_flat[gi] + ev, lo), hi)
        fetch_add(sync, _MERGED, 1)
        _bump(sync, _EVENT, _W_SLEEPS)
    if n > 0:
        slot = (n - 1) % ring
        s = idx[n - 1]
        nt = nts[slot]
        for t in range(nt):
            touched_list[t] = t_li[slot, t]
        state[0] = nt
        inv_cell = 1.0 / cell
        state[1] = int(math.floor((ref_y - sensor_y[s]) * inv_cell + 0.5)) - half + d_row
        state[2] = int(math.floor((sensor_x[s] - ref_x) * inv_cell + 0.5)) - half + d_col
    return n


class Slots:
    """The ring of ``slots`` traced scans of ``n_beams`` beams of at most
    ``m_cells`` cells in a ``window_cells``-wide window: each scan's touched
    cells, its beams without a return packed one after the other, its
    returns in groups of four laid out lane by lane (rows of four), and one
    scan's eq. 12 ratios in the same rows."""

    __slots__ = ("t_li", "t_gi", "nts", "nr_n", "nr_r", "nr_li", "nnr", "r_rows", "li_rows", "gr_row",
                 "gn4", "gz4", "gs4", "ngr", "ratios", "p_rows", "box")

    def __init__(self, n_beams: int, m_cells: int, window_cells: int, slots: int):
        w2 = int(window_cells) ** 2
        groups = (n_beams + 3) // 4
        ring = int(slots)
        rows = groups * m_cells
        # zeros: pages a scan does not reach are never made resident
        # +1: the branch-free append writes one slot past the list
        self.t_li = np.zeros((ring, w2 + 1), dtype=np.int64)
        self.t_gi = np.zeros((ring, w2 + 1), dtype=np.int64)
        self.nts = np.zeros(ring, dtype=np.int64)
        self.nr_n = np.zeros((ring, n_beams), dtype=np.int64)
        self.nr_r = np.zeros((ring, n_beams * m_cells), dtype=np.float64)
        self.nr_li = np.zeros((ring, n_beams * m_cells), dtype=np.int64)
        self.nnr = np.zeros(ring, dtype=np.int64)
        self.r_rows = np.zeros((ring, rows, 4), dtype=np.float64)
        self.li_rows = np.zeros((ring, rows, 4), dtype=np.int64)
        self.gr_row = np.zeros((ring, groups), dtype=np.int64)
        self.gn4 = np.zeros((ring, groups, 4), dtype=np.int64)
        self.gz4 = np.zeros((ring, groups, 4), dtype=np.float64)
        self.gs4 = np.zeros((ring, groups, 4), dtype=np.float64)
        self.ngr = np.zeros(ring, dtype=np.int64)
        self.ratios = np.zeros((rows, 4), dtype=np.float64)
        self.p_rows = np.zeros((rows, 4), dtype=np.float64)
        self.box = np.zeros(4, dtype=np.int64)


class Eq12Scratch:
    """One thread's scratch of eq. 12 and the fold, and the worker's rows of
    the scan it traces."""

    __slots__ = ("g", "h", "pd", "u", "e", "bits", "ratio", "order", "order_in", "n_count", "beam_n",
                 "beam_li", "beam_r")

    def __init__(self, n_beams: int, m_cells: int):
        self.g, self.h, self.pd, self.u, self.e = (np.zeros((m_cells, 4), dtype=np.float64) for _ in range(5))
        self.bits = np.zeros((m_cells, 4), dtype=np.int64)
        self.ratio = np.zeros(m_cells, dtype=np.float64)
        self.order = np.zeros(n_beams, dtype=np.int64)
        self.order_in = np.zeros(n_beams, dtype=np.int64)
        self.n_count = np.zeros(m_cells + 1, dtype=np.int64)
        self.beam_n = np.zeros(n_beams, dtype=np.int64)
        self.beam_li = np.zeros((n_beams, m_cells), dtype=np.int64)
        self.beam_r = np.zeros((n_beams, m_cells), dtype=np.float64)


class TwoThreads:
    """:func:`~irmap_gui.core.kernels.workspace.map_scans` (``bayes``) on two
    threads: this one runs :func:`merge_loop`, one worker
    :func:`worker_loop`, for the whole call.

    The worker thread is started on first use and ends with the object (or
    :meth:`close`)."""

    #: Fewer scans than twice this in a call take one thread (little to overlap).
    k_scans = 2

    def __init__(self, n_beams: int, m_cells: int, window_cells: int):
        self._slots = Slots(n_beams, m_cells, window_cells, ring_slots(n_beams, m_cells))
        self._mine = Eq12Scratch(n_beams, m_cells)
        self._theirs = Eq12Scratch(n_beams, m_cells)
        self._sync = np.zeros(64, dtype=np.int64)
        # a sleeping loop wakes at least this often (s, ns) to look for an abort
        self._timeout = np.array([0, 1_000_000], dtype=np.int64)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def map(self, log_odds, counts, lattice, sensor, active, beam_cos, beam_sin, z_cm, kind, model, ws) -> None:
        """As :func:`~irmap_gui.core.kernels.workspace.map_scans` for ``bayes``:
        the same map, counts, local map, ``ws.state`` and ``ws.region_out``."""
        import concurrent.futures

        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="irmap-trace")
        cell, ref_x, ref_y, d_row, d_col = lattice
        sx, sy, sc, ss = sensor
        md = model
        sl = self._slots
        # the previous call's local map goes first, as the one-thread kernel clears it
        nt = int(ws.state[0])
        ws.local[ws.touched_list[:nt]] = 0.0
        ws.touched[ws.touched_list[:nt]] = 0
        ws.state[0] = 0
        idx = np.flatnonzero(active).astype(np.int64)
        H, W = log_odds.shape
        sl.box[:] = (H, -1, W, -1)
        sync = self._sync
        sync[:] = 0
        sync[_GROUP] = _MASK  # no scan published
        th = self._theirs
        mi = self._mine

        timeout = self._timeout

        def work():
            try:
                worker_loop(counts, cell, ref_x, ref_y, d_row, d_col, sx, sy, sc, ss, idx, beam_cos,
                            beam_sin, z_cm, kind, md.sig_a, md.sig_b, md.sig_c, md.extent, md.alpha,
                            md.r_max, md.half, ws.touched, th.beam_n, th.beam_li, th.beam_r, sl.t_li,
                            sl.t_gi, sl.nts, sl.nr_n, sl.nr_r, sl.nr_li, sl.nnr, sl.r_rows, sl.li_rows,
                            sl.gr_row, sl.gn4, sl.gz4, sl.gs4, sl.ngr, th.order, th.order_in,
                            th.n_count, sl.p_rows, th.g, th.h, th.pd, th.u, th.e, th.bits, sl.ratios,
                            sync, timeout, sl.box)
            except BaseException:
                sync[_ABORT] = 1
                raise

        fut = self._pool.submit(work)
        try:
            merge_loop(log_odds, cell, ref_x, ref_y, d_row, d_col, sx, sy, idx, md.alpha, md.r_max,
                       md.lo, md.hi, md.half, sl.t_li, sl.t_gi, sl.nts, sl.nr_n, sl.nr_r, sl.nr_li,
                       sl.nnr, sl.r_rows, sl.li_rows, sl.gr_row, sl.gn4, sl.gz4, sl.gs4, sl.ngr, ws.local, ws.p_cache,
                       sl.p_rows, ws.product, ws.tmp_e,
                       ws.tmp_g, ws.tmp_bits, mi.ratio, mi.g, mi.h, mi.pd, mi.u, mi.e, mi.bits, sl.ratios,
                       ws.touched_list, ws.state, sync, timeout)
        finally:
            # never leave the worker writing into buffers the next call reuses
            # (a sleeping loop sees the abort within its timeout)
            sync[_ABORT] = 1
            concurrent.futures.wait([fut])
        fut.result()  # the worker's error, if any
        ws.state[6] = idx.shape[0]
        b = sl.box
        ws.region_out[:] = (b[0], b[1] + 1, b[2], b[3] + 1) if b[1] >= b[0] else (0, 0, 0, 0)
