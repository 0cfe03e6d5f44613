"""``irmap bench --compare``: the mapper side by side with plain numba
transcriptions of the same model (:mod:`irmap_gui.core.kernels.plain`), on
the same scans, in the same run.

Workloads (:func:`compare_workloads`): the paper's path (``irmap bench``'s own
workload, PB9-01); poses scattered uniformly over a 17.5 m square with random
headings (92 beams over 162 deg, ranges uniform 10-300 cm); the ``lms200``
profile (180 beams, ranges to 8 m) and the ``urg-04lx`` profile (682 beams)
along the paper's path. Every scan is mapped raw (no correction), ``bayes``;
the mapper's ``inverse`` and the plain hit/miss model are timed for scale.
What counts is cells traced per second: the same cells for all of them.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from irmap_gui.core.kernels import plain

#: The implementations compared, in the order printed.
IMPLEMENTATIONS = ("mapper", "plain_log_odds", "plain_odds", "mapper_inverse", "plain_hit_miss")


def reference_inputs(mapper, poses, ranges_cm):
    """What the plain references take for these scans, prepared by the
    mapper itself (corrected readings, beam kinds, sensor poses), so that
    both map the same readings."""
    lattice, sensor, beam_cos, beam_sin, z_cm, kind = mapper.kernel_inputs(poses, ranges_cm)
    return (*lattice, *sensor, beam_cos, beam_sin, z_cm, kind)


def run_reference(name: str, mapper, grid: np.ndarray, inputs) -> int:
    """Map ``inputs`` (:func:`reference_inputs`) into ``grid`` (in place; log-odds,
    or odds for ``plain_odds``) with the named reference and the mapper's
    model; returns the cells traced."""
    m = mapper.kernel_model
    if name == "plain_hit_miss":
        return int(plain.plain_hit_miss(grid, *inputs, m.r_max, m.lo, m.hi, m.hit_lo, m.miss_lo))
    fn = {"plain_log_odds": plain.plain_log_odds, "plain_odds": plain.plain_odds}[name]
    return int(fn(grid, *inputs, m.sig_a, m.sig_b, m.sig_c, m.alpha, m.r_max, m.lo, m.hi))


def scattered_poses(n_scans: int, seed: int, lo_cm: float, hi_cm: float) -> np.ndarray:
    """Poses uniform over the square ``[lo, hi] x [-hi, -lo]``, uniform heading."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(lo_cm, hi_cm, n_scans), -rng.uniform(lo_cm, hi_cm, n_scans),
                            rng.uniform(-np.pi, np.pi, n_scans)])


def compare_workloads(n_scans: int, seed: int):
    """``(name, spec, settings, poses, ranges)`` of each workload."""
    from irmap_gui.commands.bench import workload
    from irmap_gui.core.mapper import MapperSettings
    from irmap_gui.core.sensors import load_sensor, settings_for

    out = []
    for name, sensor in (("paper path", "pb9-01"), ("scattered", "pb9-01"), ("lms200 8 m", "lms200"),
                         ("urg-04lx", "urg-04lx")):
        spec = load_sensor(sensor)
        # the kernels compared as they trace a scan: no deskew (the plain ones have none)
        base = settings_for(spec, MapperSettings(mapping="bayes", correction="raw", deskew=False))
        margin = spec.r_max_cm + 20.0
        if name == "scattered":
            # 92 beams over 162 deg; poses over the whole 17.5 m square, the
            # grid larger by the reach so that it never grows
            spec = dataclasses.replace(spec, n_beams=92, angular_step_deg=162.0 / 91)
            s = dataclasses.replace(base, size_cm=1750.0 + 2.0 * margin).validate()
            n = min(n_scans, 635)
            poses = scattered_poses(n, seed, margin, margin + 1750.0)
            rng = np.random.default_rng(seed + 1)
            ranges = rng.uniform(10.0, 300.0, (n, spec.n_beams))
        else:
            extra = max(0.0, spec.r_max_cm - MapperSettings.r_max_cm)
            s = dataclasses.replace(base, size_cm=base.size_cm + 2.0 * extra).validate()
            poses, ranges = workload(n_scans, seed, s.grid_cells, s.cell_cm, spec=spec)
        out.append((name, spec, s, poses, ranges))
    return out


def _timed(fn):
    """Wall and CPU seconds of ``fn()``, and what it returns."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def compare(n_scans: int = 2000, seed: int = 0, repeats: int = 3, threads: int = 1) -> dict:
    """Time every implementation on every workload (single thread, best of
    ``repeats``, the implementations taking turns so that a change in the
    machine's load falls on all of them). Returns ``{"workloads": [...]}``,
    each with ``scans``, ``beams``, ``cells_per_scan``, per implementation
    ``scans_per_s`` and ``cells_per_s`` (wall clock) and ``cells_per_s_cpu``
    (this process's CPU time), and ``ratios``: the mapper's cells per CPU
    second over each reference's (``mapper_vs_plain_log_odds``,
    ``mapper_vs_plain_odds``, ``inverse_vs_plain_hit_miss``); CPU time,
    because other processes on a shared machine do not inflate it. With
    ``threads=2`` each workload also has ``two_threads``: the mapper on one
    and on two threads by wall clock
    (:func:`irmap_gui.commands.bench.time_threads`)."""
    from irmap_gui.core.mapper import Mapper

    results = []
    for name, spec, s, poses, ranges in compare_workloads(n_scans, seed):
        row = {"workload": name, "sensor": spec.name, "scans": int(len(poses)), "beams": int(spec.n_beams)}
        runs = {}
        for mapping in ("bayes", "inverse"):
            settings = dataclasses.replace(s, mapping=mapping).validate()
            mapper = Mapper(settings, spec=spec)
            mapper.run(poses[:4], ranges[:4])  # compiles (or loads) the kernel
            inputs = reference_inputs(mapper, poses, ranges)
            refs = ("plain_log_odds", "plain_odds") if mapping == "bayes" else ("plain_hit_miss",)
            for ref in refs:
                run_reference(ref, mapper, np.ones_like(mapper.grid.log_odds),
                              reference_inputs(mapper, poses[:4], ranges[:4]))

            def run_mapper(mapper=mapper):
                mapper.reset()
                mapper.grid.log_odds.fill(0.0)
                mapper.grid.counts.fill(0)
                return _timed(lambda: mapper.run(poses, ranges))[:2] + (
                    int(mapper.grid.counts.sum(dtype=np.int64)),)

            runs["mapper" if mapping == "bayes" else "mapper_inverse"] = (run_mapper, mapper)
            for ref in refs:
                grid = np.zeros_like(mapper.grid.log_odds)

                def run_ref(ref=ref, grid=grid, mapper=mapper, inputs=inputs):
                    grid.fill(1.0 if ref == "plain_odds" else 0.0)
                    return _timed(lambda: run_reference(ref, mapper, grid, inputs))

                runs[ref] = (run_ref, mapper)
        best = {k: [math.inf, math.inf, 0] for k in runs}
        for _ in range(repeats):
            for k, (fn, mapper) in runs.items():
                dt, dc, cells = fn()
                if mapper.stats.grid_growths:
                    raise RuntimeError(f"workload {name!r} left the grid")
                b = best[k]
                b[0], b[1], b[2] = min(b[0], dt), min(b[1], max(dc, 1e-9)), cells
        impl = {k: (b[0], b[2]) for k, b in best.items()}
        n = len(poses)
        row["cells_per_scan"] = round(impl["mapper"][1] / n, 1)
        row["implementations"] = {k: {"scans_per_s": round(n / dt, 1), "cells_per_s": round(c / dt, 0),
                                      "cells_per_s_cpu": round(c / best[k][1], 0),
                                      "cells_per_scan": round(c / n, 1)} for k, (dt, c) in impl.items()}
        cps = {k: b[2] / b[1] for k, b in best.items()}
        row["ratios"] = {"mapper_vs_plain_log_odds": round(cps["mapper"] / cps["plain_log_odds"], 3),
                         "mapper_vs_plain_odds": round(cps["mapper"] / cps["plain_odds"], 3),
                         "inverse_vs_plain_hit_miss": round(cps["mapper_inverse"] / cps["plain_hit_miss"], 3)}
        if threads == 2:
            from irmap_gui.commands.bench import time_threads

            row["two_threads"] = time_threads(s, poses, ranges, repeats, spec)
        results.append(row)
    return {"workloads": results, "repeats": int(repeats), "seed": int(seed), "threads": int(threads)}


def format_table(res: dict) -> str:
    """The comparison as a Markdown table: scans/s and M cells/s per
    implementation, and the ratios per traced cell."""
    head = ("| workload | beams | cells/scan | " + " | ".join(IMPLEMENTATIONS)
            + " | mapper / log-odds | mapper / odds | inverse / hit-miss |")
    lines = [head, "|" + "---|" * (6 + len(IMPLEMENTATIONS))]
    for w in res["workloads"]:
        cells = []
        for k in IMPLEMENTATIONS:
            v = w["implementations"][k]
            cells.append(f"{v['scans_per_s']:,.0f} ({v['cells_per_s'] / 1e6:.1f} M)")
        r = w["ratios"]
        lines.append(f"| {w['workload']} | {w['beams']} | {w['cells_per_scan']:,.0f} | " + " | ".join(cells)
                     + f" | {r['mapper_vs_plain_log_odds']:.2f}x | {r['mapper_vs_plain_odds']:.2f}x"
                       f" | {r['inverse_vs_plain_hit_miss']:.2f}x |")
    two = [w for w in res["workloads"] if w.get("two_threads")]
    if two:
        lines.append("\n| workload | mapper, 1 thread | 2 threads | 2 / 1 | CPU 2 / 1 | bound 2 / 1 | same map |")
        lines.append("|---|---|---|---|---|---|---|")
        for w in two:
            t = w["two_threads"]
            lines.append(f"| {w['workload']} | {t['scans_per_s_1t']:,.0f} | {t['scans_per_s_2t']:,.0f} | "
                         f"{t['two_vs_one']:.2f}x | {t['cpu_2t_vs_1t']:.2f}x | "
                         + ("-" if t['bound_2t_vs_1t'] is None else f"{t['bound_2t_vs_1t']:.2f}x")
                         + f" | {'yes' if t['bit_identical'] else 'NO'} |")
    return "\n".join(lines) + ("\n(scans/s and M cells traced per second, wall clock; ratios per traced cell "
                               "by CPU time, same run; two threads against one by wall clock; bound: one thread's CPU time over "
                               "the busier of the two threads' own, what two free cores would give at most)")
