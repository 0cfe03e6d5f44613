"""MCAP files with ROS 2 messages, read with ``mcap`` and ``mcap-ros2-support``.

Read front to back with the non-seeking reader, so a file cut short (no
summary at its end) still gives every message before the cut. The libraries
are imported when a file is opened, not at start-up.
"""

from __future__ import annotations

from pathlib import Path

from irmap_gui.core.spec import SensorSpec
from irmap_gui.store.readers.base import LogReadError, ReadProblem
from irmap_gui.store.readers.ros import LASER_SCAN, ScanCollector, choose_topics, normalise_type


def _records(path: Path):
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as fh:
        # in file order: the library's log-time order holds the whole file in memory
        # (and gives nothing of a file cut short); the scans are put in log-time
        # order afterwards (ScanCollector)
        yield from NonSeekingReader(fh, validate_crcs=True).iter_messages(log_time_order=False)


def read_mcap(path, spec: SensorSpec | None = None, *, scan_topic=None, odom_topic=None,
              cancel=None):
    """Read the LaserScans and odometry of an MCAP file (ROS 2 ``cdr`` encoding)."""
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise LogReadError(f"{path}: no such log file")
    # one pass for the topics (channels come before their messages), one to decode
    topics: dict[str, str] = {}
    problems: list[ReadProblem] = []
    k = 0
    try:
        for k, (schema, channel, _msg) in enumerate(_records(path), 1):
            if schema is not None and channel.topic not in topics:
                topics[channel.topic] = normalise_type(schema.name)
    except Exception as exc:
        problems.append(ReadProblem(str(path), f"after message {k}",
                                    f"the file is damaged or cut short ({exc})"))
    scan_topic, odom_topic, odom_type = choose_topics(path, topics, scan_topic, odom_topic)
    col = ScanCollector(path, "mcap", spec, scan_topic, odom_topic)
    col.problems.extend(problems)
    decoders: dict[int, object] = {}
    factory = DecoderFactory()
    k = 0
    try:
        for k, (schema, channel, msg) in enumerate(_records(path), 1):
            if channel.topic not in (scan_topic, odom_topic):
                continue
            if cancel is not None and k % 1024 == 0 and cancel():
                raise LogReadError(f"reading {path} was cancelled")
            where = f"message {k} ({channel.topic})"
            dec = decoders.get(channel.schema_id)
            if dec is None:
                dec = factory.decoder_for(channel.message_encoding, schema)
                if dec is None:
                    raise LogReadError(f"{path}: {channel.topic} is encoded as "
                                       f"{channel.message_encoding!r}, not ROS 2 cdr")
                decoders[channel.schema_id] = dec
            try:
                decoded = dec(msg.data)
            except Exception as exc:  # a damaged message: skip it, keep the rest
                col.problems.append(ReadProblem(str(path), where, f"cannot decode: {exc}"))
                continue
            if topics[channel.topic] == LASER_SCAN:
                col.laser(decoded, msg.log_time * 1e-9, where, log_time=msg.log_time)
            else:
                col.odometry(decoded, odom_type)
    except LogReadError:
        raise
    except Exception:
        pass  # the damage was reported by the first pass
    return col.result({"topics": topics, "scan_topic": scan_topic, "odom_topic": odom_topic})
