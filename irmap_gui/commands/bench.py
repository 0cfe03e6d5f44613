"""``irmap bench``: how fast the mapper maps (scans and beam-cells per second).

The workload is the one the project's speed goal names, for a sensor profile
(``--sensor``, default ``pb9-01``): scans of the profile's beams with raw
ranges uniform from its minimum range to its R_max (for the PB9-01, 91 beams
and 10-300 cm; whole millimetres, as every reading from the wire is), from
poses along a random path over the grid, mapped by the full eq. 12 mapper
(``bayes``, ``nn``) into a 351 x 351 grid (larger by twice the extra R_max
for a longer-reaching scanner) and, to show that the cost of a scan does not
depend on the grid's size, into a 3501 x 3501 grid.
What is timed is :meth:`irmap_gui.core.mapper.Mapper.run`, the kernel that
``Mapper.step`` and replay use.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import sys
import time

import numpy as np

from irmap_gui.commands.progress import Progress
from irmap_gui.core.settings import CORRECTIONS, MAPPINGS
from irmap_gui.errors import EXIT_OK, UserError


def random_path(n_scans: int, seed: int, lo_cm: float, hi_cm: float, step_cm: float = 3.0) -> np.ndarray:
    """Poses along a random path inside the square ``[lo, hi] x [-hi, -lo]``.

    The heading wanders (normal steps of 0.2 rad), the robot moves
    ``step_cm`` per scan (about the paper's 18 cm/s at 160 ms), and it turns
    back at the square's edges.

    Returns
    -------
    (n_scans, 3) ndarray of float64
        x_cm, y_cm, theta_rad.
    """
    rng = np.random.default_rng(seed)
    turns = rng.normal(0.0, 0.2, n_scans)
    poses = np.empty((n_scans, 3))
    x, y, t = (lo_cm + hi_cm) / 2, -(lo_cm + hi_cm) / 2, 0.0
    for i in range(n_scans):
        t += turns[i]
        x += step_cm * math.cos(t)
        y += step_cm * math.sin(t)
        if not lo_cm <= x <= hi_cm:
            t = math.pi - t
            x = min(max(x, lo_cm), hi_cm)
        if not -hi_cm <= y <= -lo_cm:
            t = -t
            y = min(max(y, -hi_cm), -lo_cm)
        poses[i] = x, y, t
    return poses


def workload(n_scans: int, seed: int, grid_cells: int, cell_cm: float = 5.0, n_beams: int | None = None,
             margin_cm: float | None = None, spec=None):
    """Poses over the whole grid (kept ``margin_cm``, default R_max + 20 cm,
    from its edges so that it never grows) and raw ranges uniform from the
    profile's minimum range to its R_max (``spec``, default the PB9-01: 91
    beams, 10-300 cm), whole millimetres."""
    from irmap_gui.core.spec import PB9_01

    spec = PB9_01 if spec is None else spec
    n_beams = spec.n_beams if n_beams is None else n_beams
    margin_cm = spec.r_max_cm + 20.0 if margin_cm is None else margin_cm
    size = (grid_cells - 1) * cell_cm
    poses = random_path(n_scans, seed, margin_cm, size - margin_cm)
    rng = np.random.default_rng(seed + 1)
    ranges = np.round(rng.uniform(spec.min_range_cm, spec.r_max_cm, (n_scans, n_beams)) * 10.0) / 10.0
    return poses, ranges


def _time_runs(settings, poses, ranges, repeats, progress=None, done=0, spec=None):
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.core.spec import PB9_01

    mapper = Mapper(settings, spec=PB9_01 if spec is None else spec)
    mapper.run(poses[:8], ranges[:8])  # loads (or compiles) the kernels
    rates = []
    cpu_rates = []
    for _ in range(repeats):
        mapper.reset()
        # touch the new grid's memory first: the operating system maps the
        # pages of a fresh array on first write, which would charge a 3501 x
        # 3501 grid for page faults rather than for mapping
        mapper.grid.log_odds.fill(0.0)
        mapper.grid.counts.fill(0)
        t0 = time.perf_counter()
        c0 = time.process_time()
        mapper.run(poses, ranges)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        rates.append(len(poses) / dt)
        cpu_rates.append(len(poses) / max(dc, 1e-9))
        done += 1
        if progress is not None:
            progress.update(done)
    if mapper.stats.grid_growths:
        raise RuntimeError("benchmark path left the grid")
    return rates, cpu_rates, mapper, done


def time_threads(settings, poses, ranges, repeats, spec=None) -> dict:
    """``Mapper.run`` with one thread and with two (``Mapper(threads=2)``),
    taking turns so that a change in the machine's load falls on both; wall
    clock (CPU time cannot show two cores at work). Returns the best
    ``scans_per_s_1t`` and ``scans_per_s_2t``, their ratio ``two_vs_one``,
    ``cpu_2t_vs_1t`` (the CPU time two threads spend over one's),
    ``bound_2t_vs_1t`` (one thread's CPU time over the larger of the two
    threads' own: what two free cores would give at most, which the load of
    a shared machine does not change) and whether the maps are
    ``bit_identical``."""
    from irmap_gui.core.mapper import Mapper
    from irmap_gui.core.spec import PB9_01

    spec = PB9_01 if spec is None else spec
    mappers = {t: Mapper(settings, spec=spec, threads=t) for t in (1, 2)}
    for m in mappers.values():
        m.run(poses[:64], ranges[:64])  # loads (or compiles) the kernels
    wall = {1: math.inf, 2: math.inf}
    cpu = {1: math.inf, 2: math.inf}
    busiest = math.inf  # the two-thread run's busier thread, CPU seconds
    for _ in range(repeats):
        for t, m in mappers.items():
            m.reset()
            m.grid.log_odds.fill(0.0)
            m.grid.counts.fill(0)
            t0 = time.perf_counter()
            c0 = time.process_time()
            m.run(poses, ranges)
            wall[t] = min(wall[t], time.perf_counter() - t0)
            cpu[t] = min(cpu[t], max(time.process_time() - c0, 1e-9))
            if t == 2 and m._two is not None:
                busiest = min(busiest, max(max(m._two.last_cpu), 1e-9))
    n = len(poses)
    return {"scans_per_s_1t": round(n / wall[1], 1), "scans_per_s_2t": round(n / wall[2], 1),
            "two_vs_one": round(wall[1] / wall[2], 3), "cpu_2t_vs_1t": round(cpu[2] / cpu[1], 3),
            "bound_2t_vs_1t": None if math.isinf(busiest) else round(cpu[1] / busiest, 3),
            "bit_identical": bool(np.array_equal(mappers[1].grid.log_odds, mappers[2].grid.log_odds)
                                  and np.array_equal(mappers[1].grid.counts, mappers[2].grid.counts))}


def _spin(seconds: float) -> float:
    """Iterations per second of a plain Python loop run for ``seconds``."""
    n = 0
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        n += 1
    return n / seconds


def python_share_while_mapping(mapper, poses, ranges, seconds: float = 0.5, batch: int = 16) -> float:
    """How fast this thread runs Python while another maps, relative to alone.

    A worker thread maps ``batch`` scans per ``Mapper.run`` call, over and
    over, as the GUI's worker does; this thread meanwhile runs a Python loop
    (standing for the GUI thread). Near 1.0: the kernels leave the GIL free
    (on a machine with a core for each thread); a kernel that held it would
    bring it down to about the share of time spent outside the kernel.

    Returns
    -------
    float
        Loop rate with the worker mapping / loop rate alone.
    """
    import threading

    batch = max(1, min(batch, len(poses) // 2))
    n = len(poses) - batch
    alone = _spin(seconds)
    stop = threading.Event()

    def work():
        i = 0
        while not stop.is_set():
            j = (i * batch) % n
            mapper.run(poses[j:j + batch], ranges[j:j + batch])
            i += 1

    worker = threading.Thread(target=work, name="bench-mapper")
    worker.start()
    try:
        busy = _spin(seconds)
    finally:
        stop.set()
        worker.join()
    return busy / alone


def run_benchmark(n_scans: int = 10000, seed: int = 0, repeats: int = 5, quiet: bool = True,
                  mapping: str = "bayes", correction: str = "nn", sensor="pb9-01", threads: int = 1) -> dict:
    """Time the mapper; return the figures (see ``docs/mapping.md``).

    Returns
    -------
    dict
        ``scans_per_s`` (best of ``repeats``, 351 x 351), ``scans_per_s_median``,
        ``scans_per_s_3501`` / ``..._median`` (3501 x 3501), ``ratio_3501``,
        ``scans_per_s_step`` (one ``Mapper.step`` call per scan),
        ``scans_per_s_cpu`` / ``scans_per_s_3501_cpu`` (by this process's CPU
        time, which other processes on the machine do not inflate), ``beams``,
        ``grid``, ``beam_cells_per_scan``, ``cells_per_s`` (beam-cells per
        second: ``scans_per_s`` times ``beam_cells_per_scan``, the figure to
        compare across scanners), ``sensor``, ``first_step_s``,
        ``python_share_while_mapping`` (:func:`python_share_while_mapping`;
        None when the process may use only one CPU) and the workload; with
        ``threads=2`` also ``two_threads`` (:func:`time_threads` on the
        351 x 351 grid; the figures above stay one thread's).
    """
    from irmap_gui.core.mapper import Mapper, MapperSettings
    from irmap_gui.core.sensors import load_sensor, settings_for

    try:
        spec = load_sensor(sensor)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    if n_scans < 10:
        raise UserError(f"--scans must be at least 10, got {n_scans}")
    if repeats < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    if threads not in (1, 2):
        raise UserError(f"--threads must be 1 or 2, got {threads}")
    t0 = time.perf_counter()
    first = Mapper(spec=spec)
    first.step((spec.r_max_cm + 30.0, -(spec.r_max_cm + 30.0), 0.0),
               np.full(first.n_beams, spec.r_max_cm / 2.0))
    first_step_s = time.perf_counter() - t0

    base = settings_for(spec, MapperSettings(mapping=mapping, correction=correction))
    # room for the path whatever the reach: the PB9-01's 351 cells, plus twice the extra R_max
    extra = max(0.0, spec.r_max_cm - MapperSettings.r_max_cm)
    small = dataclasses.replace(base, size_cm=base.size_cm + 2.0 * extra).validate()
    large = dataclasses.replace(base, size_cm=3500 * small.cell_cm).validate()
    progress = Progress(2 * repeats + 1, "bench", quiet=quiet)
    poses, ranges = workload(n_scans, seed, small.grid_cells, small.cell_cm, spec=spec)
    rates, cpu, mapper, done = _time_runs(small, poses, ranges, repeats, progress, spec=spec)
    cells_per_scan = float(mapper.grid.counts.sum(dtype=np.float64)) / n_scans
    poses_l, ranges_l = workload(n_scans, seed, large.grid_cells, large.cell_cm, spec=spec)
    rates_l, cpu_l, _, done = _time_runs(large, poses_l, ranges_l, repeats, progress, done, spec=spec)

    # one Python call per scan, as a live session maps
    n_step = min(n_scans, 2000)
    mapper.reset()
    t1 = time.perf_counter()
    for i in range(n_step):
        mapper.step(poses[i], ranges[i])
    step_rate = n_step / (time.perf_counter() - t1)
    # two threads on one CPU (e.g. under taskset -c 0) would share it
    # whatever the GIL does: the figure needs a CPU for each
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    python_share = None
    if cpus >= 2:
        mapper.reset()
        python_share = round(python_share_while_mapping(mapper, poses, ranges), 3)
    two = time_threads(small, poses, ranges, repeats, spec) if threads == 2 else None
    progress.update(done + 1)
    progress.close()

    best, best_l = max(rates), max(rates_l)
    import numba

    return {
        "sensor": spec.name,
        "scans_per_s": round(best, 1),
        "cells_per_s": round(best * cells_per_scan, 0),
        "scans_per_s_median": round(statistics.median(rates), 1),
        "scans_per_s_3501": round(best_l, 1),
        "scans_per_s_3501_median": round(statistics.median(rates_l), 1),
        "ratio_3501": round(best_l / best, 3),
        "scans_per_s_step": round(step_rate, 1),
        # CPU time of this process: the figure with other processes' share
        # of the cores taken out (wall-clock figures above include it)
        "scans_per_s_cpu": round(max(cpu), 1),
        "scans_per_s_3501_cpu": round(max(cpu_l), 1),
        "ratio_3501_cpu": round(max(cpu_l) / max(cpu), 3),
        "beams": int(mapper.n_beams),
        "grid": [small.grid_cells, small.grid_cells],
        "grid_3501": [large.grid_cells, large.grid_cells],
        "beam_cells_per_scan": round(cells_per_scan, 1),
        "scans": int(n_scans),
        "repeats": int(repeats),
        "seed": int(seed),
        "mapping": small.mapping,
        "correction": small.correction,
        "ranges": f"raw, uniform {spec.min_range_cm:g}-{spec.r_max_cm:g} cm, whole mm",
        "first_step_s": round(first_step_s, 3),
        "python_share_while_mapping": python_share,
        "threads": int(threads),
        "two_threads": two,
        "numba": numba.__version__,
        "cpus": os.cpu_count(),
    }


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "bench", help="time the mapper (scans per second)",
        description="Time the full eq. 12 mapper on random scans of a sensor profile (default "
                    "the PB9-01's 91 beams) along a random path, into a 351x351 (larger for "
                    "a longer R_max) and a 3501x3501 grid. Run it a few times: the figure "
                    "depends on what else the machine is doing.")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--scans", type=int, default=None, help="scans per timed run (default 10000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the path and ranges (default 0)")
    p.add_argument("--repeats", type=int, default=None, help="timed runs per grid (default 5); the best is reported")
    p.add_argument("--mapping", choices=MAPPINGS, default="bayes",
                   help="mapping to time (default bayes: the full eq. 12)")
    p.add_argument("--correction", choices=CORRECTIONS, default="nn",
                   help="range correction (default nn)")
    p.add_argument("--sensor", default="pb9-01", metavar="NAME|FILE",
                   help="sensor profile: a bundled name (pb9-01, urg-04lx, lms200) or a profile "
                        "file (default pb9-01; docs/sensors.md)")
    p.add_argument("--compare", action="store_true",
                   help="time the mapper side by side with plain numba transcriptions of the same "
                        "model on four workloads (paper path, scattered poses, lms200, urg-04lx), "
                        "single thread; prints scans/s, cells/s and the ratios (--scans default 2000, "
                        "--repeats default 3)")
    p.add_argument("--threads", type=int, choices=(1, 2), default=1,
                   help="2: also time Mapper.run on two threads (the geometry of the next scans "
                        "traced while this one merges; the same map bit for bit), by wall clock, "
                        "beside one thread's figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.compare:
        from irmap_gui.commands.bench_compare import compare, format_table

        n = 2000 if args.scans is None else args.scans
        reps = 3 if args.repeats is None else args.repeats
        if n < 10 or reps < 1:
            raise UserError(f"--scans must be at least 10 and --repeats at least 1, got {n} and {reps}")
        res = compare(n, args.seed, reps, threads=args.threads)
        print(json.dumps(res) if args.json else format_table(res))
        sys.stdout.flush()
        return EXIT_OK
    res = run_benchmark(10000 if args.scans is None else args.scans, args.seed,
                        5 if args.repeats is None else args.repeats, quiet=args.quiet or args.json,
                        mapping=args.mapping, correction=args.correction, sensor=args.sensor,
                        threads=args.threads)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"mapper ({res['sensor']}, {res['mapping']}, {res['correction']}): {res['scans_per_s']:,.0f} scans/s "
              f"({res['cells_per_s']:,.0f} beam-cells/s) on {res['grid'][0]}x{res['grid'][1]} "
              f"(best of {res['repeats']}, median {res['scans_per_s_median']:,.0f}); "
              f"{res['scans_per_s_3501']:,.0f} on 3501x3501 ({res['ratio_3501']:.2f}x); "
              f"{res['beams']} beams, {res['beam_cells_per_scan']:.0f} beam-cells per scan; "
              f"one step per call: {res['scans_per_s_step']:,.0f} scans/s; "
              f"by CPU time: {res['scans_per_s_cpu']:,.0f} / {res['scans_per_s_3501_cpu']:,.0f}"
              + ("" if res["python_share_while_mapping"] is None else
                 f"; another thread's Python while mapping: {res['python_share_while_mapping']:.0%} of its speed alone")
              + ("" if res["two_threads"] is None else
                 f"; two threads: {res['two_threads']['scans_per_s_2t']:,.0f} scans/s against one's "
                 f"{res['two_threads']['scans_per_s_1t']:,.0f} ({res['two_threads']['two_vs_one']:.2f}x, wall clock)"))
    sys.stdout.flush()
    return EXIT_OK
