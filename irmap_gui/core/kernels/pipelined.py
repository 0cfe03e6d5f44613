"""The ``bayes`` scan kernel on two cores: the geometry of the next scans
traced in a second thread while this one weighs and merges the scans before.

A scan's geometry (its beams' cells, their distances and order, the scan's
touched cells, the counts and the changed box; :func:`.scan._trace_scan`)
does not read the map's log-odds, only eq. 12 and the merge do
(:func:`.scan._weigh_scan`). So :func:`trace_batch` can run ahead on a batch
of scans while :func:`weigh_batch` works through the batch before it, in
scan order, reading the map as the scans before left it. Both call the very
functions the one-thread kernel (:func:`.scan.map_scans_kernel`) calls, in
the same order per scan, so the map is the same bit for bit; the tests check
it. Two batches of buffers take turns (:class:`BatchBuffers`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from irmap_gui.core.kernels.scan import _trace_scan, _weigh_scan, _weigh_scratch


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def trace_batch(counts, cell, ref_x, ref_y, d_row, d_col, sensor_x, sensor_y, sensor_cos, sensor_sin,
                idx, beam_cos, beam_sin, z_cm, kind, sig_a, sig_b, sig_c, extent, r_max, half,
                mask, b_n, b_li, b_r, t_li, t_gi, nts, box):
    """The geometry of scans ``idx`` into row ``k`` of the batch buffers
    (``b_n``, ``b_li``, ``b_r``: each beam's cells; ``t_li``, ``t_gi``, ``nts``:
    the scan's touched cells), their counts into ``counts``, their cells' box
    into ``box`` (inclusive). ``beam_cos``/``beam_sin`` hold one row per
    scan or one for all (:func:`.scan.map_scans_kernel`). ``mask`` (the window, all zero) marks the
    touched cells while a scan is traced and is cleared after it."""
    nrows, ncols = counts.shape
    counts_flat = counts.reshape(-1)
    wsize = 2 * half + 1
    inv_cell = 1.0 / cell
    for k in range(idx.shape[0]):
        s = idx[k]
        u0 = (sensor_x[s] - ref_x) * inv_cell + 0.5
        v0 = (ref_y - sensor_y[s]) * inv_cell + 0.5
        wr0 = int(math.floor(v0)) - half
        wc0 = int(math.floor(u0)) - half
        lis = t_li[k]
        row = s if beam_cos.shape[0] > 1 else 0
        nt = _trace_scan(u0, v0, sensor_cos[s], sensor_sin[s], beam_cos[row], beam_sin[row], z_cm[s], kind[s],
                         sig_a, sig_b, sig_c, extent, r_max, cell, d_row, d_col, nrows, ncols,
                         wr0, wc0, wsize, b_n[k], b_li[k], b_r[k], mask, lis, t_gi[k], counts_flat, box)
        nts[k] = nt
        for t in range(nt):
            mask[np.uintp(lis[t])] = 0


@njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
def weigh_batch(log_odds, cell, ref_x, ref_y, d_row, d_col, sensor_x, sensor_y, idx, z_cm, kind,
                sig_a, sig_b, sig_c, alpha, r_max, lo, hi, half, final,
                b_n, b_li, b_r, t_li, t_gi, nts, local, cleared, p_cache, product,
                tmp_e, tmp_g, tmp_bits, touched_list, state):
    """Eq. 12 and the merge of the traced scans ``idx`` (:func:`trace_batch`'s
    rows), in order. With ``final`` the last one's local map stays in
    ``local`` and ``touched_list``/``state`` say where, as the one-thread
    kernel leaves them. ``cleared`` is a window-sized scratch that
    :func:`.scan._weigh_scan` zeroes (the trace thread owns the real mask)."""
    nbeam = z_cm.shape[1]
    m = b_li.shape[2]
    scratch = _weigh_scratch(m, nbeam)
    lo_flat = log_odds.reshape(-1)
    nb = idx.shape[0]
    for k in range(nb):
        s = idx[k]
        keep = final and k == nb - 1
        _weigh_scan(z_cm[s], kind[s], b_n[k], b_li[k], b_r[k], t_li[k], t_gi[k], nts[k], keep,
                    lo_flat, lo, hi, sig_a, sig_b, sig_c, alpha, r_max, local, cleared,
                    p_cache, product, tmp_e, tmp_g, tmp_bits, scratch)
    if final and nb > 0:
        k = nb - 1
        s = idx[k]
        nt = nts[k]
        for t in range(nt):
            touched_list[t] = t_li[k, t]
        state[0] = nt
        inv_cell = 1.0 / cell
        state[1] = int(math.floor((ref_y - sensor_y[s]) * inv_cell + 0.5)) - half + d_row
        state[2] = int(math.floor((sensor_x[s] - ref_x) * inv_cell + 0.5)) - half + d_col


class BatchBuffers:
    """One batch of traced scans: ``k_scans`` scans of ``n_beams`` beams of at
    most ``m_cells`` cells, in a ``window_cells``-wide window."""

    __slots__ = ("b_n", "b_li", "b_r", "t_li", "t_gi", "nts", "box")

    def __init__(self, k_scans: int, n_beams: int, m_cells: int, window_cells: int):
        w2 = int(window_cells) ** 2
        # zeros: pages untouched by short beams are never made resident
        self.b_n = np.zeros((k_scans, n_beams), dtype=np.int64)
        self.b_li = np.zeros((k_scans, n_beams, m_cells), dtype=np.int64)
        self.b_r = np.zeros((k_scans, n_beams, m_cells), dtype=np.float64)
        # +1: the branch-free append writes one slot past the list
        self.t_li = np.zeros((k_scans, w2 + 1), dtype=np.int64)
        self.t_gi = np.zeros((k_scans, w2 + 1), dtype=np.int64)
        self.nts = np.zeros(k_scans, dtype=np.int64)
        self.box = np.zeros(4, dtype=np.int64)


def batch_scans(n_beams: int, m_cells: int) -> int:
    """Scans per batch: three, whatever the scan's size. With :data:`RING`
    batches this keeps what the two threads share small enough to stay near
    the processors; measured by the busier thread's CPU time, three scans in
    three batches did better than five to eight scans in eight on three of
    the four benchmark workloads and as well on the fourth."""
    return 3


#: Batches of buffers the trace thread may run ahead by.
RING = 3


class TwoThreads:
    """:func:`~irmap_gui.core.kernels.workspace.map_scans` (``bayes``) on two
    threads: this one weighs and merges, one worker traces up to
    :data:`RING` batches ahead (hand-over through two queues of buffers, so
    that neither thread waits while the other has work).

    The worker is started on first use and ends with the object (or
    :meth:`close`)."""

    def __init__(self, n_beams: int, m_cells: int, window_cells: int):
        self.k_scans = batch_scans(n_beams, m_cells)
        self._bufs = [BatchBuffers(self.k_scans, n_beams, m_cells, window_cells) for _ in range(RING)]
        self._cleared = np.zeros(int(window_cells) ** 2, dtype=np.uint8)
        self._pool = None
        #: CPU seconds of the last :meth:`map` in this thread and in the
        #: worker (each waits blocked, so this is its work, whatever the load)
        self.last_cpu = (0.0, 0.0)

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
        import queue
        import time

        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="irmap-trace")
        cell, ref_x, ref_y, d_row, d_col = lattice
        sx, sy, sc, ss = sensor
        md = model
        # the previous call's local map goes first, as the one-thread kernel clears it
        nt = int(ws.state[0])
        ws.local[ws.touched_list[:nt]] = 0.0
        ws.touched[ws.touched_list[:nt]] = 0
        ws.state[0] = 0
        idx = np.flatnonzero(active).astype(np.int64)
        k = self.k_scans
        batches = [idx[i:i + k] for i in range(0, idx.shape[0], k)]
        H, W = log_odds.shape
        free = queue.SimpleQueue()
        filled = queue.SimpleQueue()
        for b in self._bufs:
            b.box[:] = (H, -1, W, -1)
            free.put(b)
        stop = []
        worker_cpu = [0.0]

        def produce():
            c0 = time.thread_time()
            try:
                trace_all()
            finally:
                worker_cpu[0] = time.thread_time() - c0

        def trace_all():
            for batch in batches:
                buf = free.get()
                if stop:
                    return
                try:
                    trace_batch(counts, cell, ref_x, ref_y, d_row, d_col, sx, sy, sc, ss, batch,
                                beam_cos, beam_sin, z_cm, kind, md.sig_a, md.sig_b, md.sig_c,
                                md.extent, md.r_max, md.half, ws.touched, buf.b_n, buf.b_li,
                                buf.b_r, buf.t_li, buf.t_gi, buf.nts, buf.box)
                except BaseException as exc:
                    filled.put(exc)
                    raise
                filled.put(buf)

        fut = self._pool.submit(produce)
        c0 = time.thread_time()
        try:
            for i, batch in enumerate(batches):
                buf = filled.get()
                if isinstance(buf, BaseException):
                    raise buf
                weigh_batch(log_odds, cell, ref_x, ref_y, d_row, d_col, sx, sy, batch, z_cm, kind,
                            md.sig_a, md.sig_b, md.sig_c, md.alpha, md.r_max, md.lo, md.hi, md.half,
                            i == len(batches) - 1, buf.b_n, buf.b_li, buf.b_r, buf.t_li, buf.t_gi,
                            buf.nts, ws.local, self._cleared, ws.p_cache, ws.product, ws.tmp_e,
                            ws.tmp_g, ws.tmp_bits, ws.touched_list, ws.state)
                free.put(buf)
        finally:
            # never leave the worker writing into buffers the next call reuses
            stop.append(True)
            free.put(None)
            concurrent.futures.wait([fut])
        self.last_cpu = (time.thread_time() - c0, worker_cpu[0])
        ws.state[6] = idx.shape[0]
        r0 = min(int(b.box[0]) for b in self._bufs)
        r1 = max(int(b.box[1]) for b in self._bufs)
        c0 = min(int(b.box[2]) for b in self._bufs)
        c1 = max(int(b.box[3]) for b in self._bufs)
        ws.region_out[:] = (r0, r1 + 1, c0, c1 + 1) if r1 >= r0 else (0, 0, 0, 0)
