"""The mapper side by side with plain numba transcriptions of the same model
(``irmap bench --compare``), for the long runs: several rounds, each printed
as it ends, so that a busy machine shows in the spread of the ratios.

Run: ``taskset -c 0 python benchmarks/bench_references.py [--rounds R] [--scans N] [--repeats K] [--json]``
(``--threads 2`` without ``taskset``: also the mapper on two threads against one, wall clock).
"""

import argparse
import json
import statistics

from irmap_gui.commands.bench_compare import compare, format_table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scans", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, choices=(1, 2), default=1)
    ap.add_argument("--json", action="store_true", help="one JSON object per round, then the medians")
    a = ap.parse_args()
    ratios = {}
    for r in range(a.rounds):
        res = compare(a.scans, a.seed + r, a.repeats, threads=a.threads)
        print(json.dumps(res) if a.json else f"round {r + 1}\n{format_table(res)}\n", flush=True)
        for w in res["workloads"]:
            for k, v in w["ratios"].items():
                ratios.setdefault(w["workload"], {}).setdefault(k, []).append(v)
            if "two_threads" in w:
                ratios[w["workload"]].setdefault("two_vs_one", []).append(w["two_threads"]["two_vs_one"])
    medians = {w: {k: statistics.median(v) for k, v in d.items()} for w, d in ratios.items()}
    if a.json:
        print(json.dumps({"median_ratios": medians}))
    else:
        print("median ratios over the rounds:")
        for w, d in medians.items():
            print(f"  {w}: " + ", ".join(f"{k} {v:.2f}x" for k, v in d.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
