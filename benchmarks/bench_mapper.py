"""Mapper throughput: the same measurement as ``irmap bench``.

Run: ``python benchmarks/bench_mapper.py [--json] [--scans N] [--seed S]``
(``taskset -c 0`` in front pins it to one core).
"""

import sys

from irmap_gui.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
