"""``irmap convert FILE -o OUT.irlog``: any log the app reads, written as an ``.irlog``.

The scans are encoded as the wire's own frames (``$ID`` with the beam
layout, ``$ODO`` poses, ``$SCAN`` ranges in whole mm), so the ``.irlog``
replays through the live decoding path with the same scans (ranges rounded
to whole mm, poses to mm and milli-degrees). See docs/log-formats.md.
"""

from __future__ import annotations

import json
import sys

from irmap_gui.commands.log_options import add_log_options, source_options
from irmap_gui.commands.outputs import add_overwrite_argument, check_output_file
from irmap_gui.commands.progress import Progress


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "convert",
        help="write a CARMEN log, ROS 2 bag or MCAP file as an .irlog",
        description="Read a log (the format is told by its content) and write its scans and "
                    "poses as an .irlog of wire frames. See docs/log-formats.md.",
    )
    p.add_argument("log", metavar="FILE",
                   help="the log: CARMEN log (plain or gzipped), ROS 2 bag folder or .db3, MCAP "
                        "file, or an .irlog")
    p.add_argument("-o", "--output", metavar="OUT.irlog", required=True, help="the .irlog to write")
    add_log_options(p)
    add_overwrite_argument(p, "an existing OUT.irlog")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    from irmap_gui.core.spec import PB9_01
    from irmap_gui.pipeline.sources import open_log_source
    from irmap_gui.store.readers import sensor_summary
    from irmap_gui.store.readers.to_irlog import write_irlog

    out = check_output_file("--output", args.output, args.overwrite, ".irlog")
    # an .irlog whose header names no sensor is the PB9-01's
    log = open_log_source(args.log, PB9_01, **source_options(args))
    for p in log.problems:
        print(f"irmap convert: warning: {p}", file=sys.stderr)
    for msg in log.device_problems:
        print(f"irmap convert: warning: {args.log}: {msg}", file=sys.stderr)
    bar = Progress(max(len(log), 1), "converting", quiet=args.quiet)
    n = write_irlog(log, out, overwrite=args.overwrite, progress=lambda done, total: bar.update(done))
    bar.close()
    summary = {"input": str(args.log), "format": getattr(log, "format", "irlog"),
               "sensor": sensor_summary(log.spec), "scans": n, "output": str(out),
               "problems": [str(p) for p in log.problems]}
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(f"wrote {out}: {n} scans of {summary['format']} log {args.log} "
              f"({log.spec.n_beams} beams, {len(log.problems)} problems)")
    return 0
