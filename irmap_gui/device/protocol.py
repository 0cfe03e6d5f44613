"""The irmap wire protocol: ASCII frames, CRC-16, encoders and a streaming decoder.

A frame is one line ``$TYPE,field,...*CCCC\\r\\n``. ``CCCC`` is the
CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) of
the payload, the bytes strictly between ``$`` and ``*``, written as exactly
four upper-case hex digits. Integers on the wire are mm, milli-degrees and ms.
The full reference, with every field and the parsing rules, is
``docs/protocol.md``.

The decoder does no I/O: :meth:`FrameDecoder.feed` takes any chunk of bytes
and returns the frames completed by it. Its output depends only on the byte
stream, never on how the stream was cut into chunks, so live data, replayed
logs and the virtual robot give the same frames.
"""

from __future__ import annotations

import binascii
import collections
import re
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from irmap_gui.core.spec import PB9_01

#: Version of this protocol, sent in the ``ID`` frame.
PROTOCOL_VERSION = 1
#: Default serial settings: 115200 baud, 8 data bits, no parity, 1 stop bit.
DEFAULT_BAUD = 115200
#: Longest frame in bytes, from ``$`` to ``\n`` inclusive.
MAX_FRAME_BYTES = 1024
#: Range value that means "no return" (specular loss, nothing in reach).
NO_RETURN_MM = 0
#: Largest range the wire can carry (mm).
MAX_RANGE_MM = 65535
#: Most beams an ``ID`` frame may announce; a decoder's own limit is its sensor's
#: beam count (:class:`FrameDecoder`). A scan too wide for one frame comes as
#: ``$SCANP`` parts (:func:`encode_scan_frames`).
MAX_BEAMS = 4096
#: Beams per ``$SCANP`` part: the widest part (every range 5 digits) fits a frame.
PART_BEAMS = 160

_U32 = 2**32 - 1
_I32 = 2**31 - 1

#: Host -> device command names and their number of integer arguments.
COMMANDS: dict[str, int] = {
    "START": 0,   # stream scans (and odometry) continuously
    "STOP": 0,    # stop streaming
    "ONCE": 0,    # send a single scan
    "RATE": 1,    # scan period in ms
    "IDENT": 0,   # send the ID frame
    "DRIVE": 2,   # drive at v (mm/s) and omega (mdeg/s)
    "HALT": 0,    # stop the wheels
    "PLATE": 1,   # calibration rig: move the plate to this distance (mm)
}

#: Reasons a line is rejected, as counted in :attr:`DecoderStats.rejected`.
REJECT_REASONS = (
    "no_start",            # a line with no '$' (noise, a frame whose '$' was hit)
    "too_long",            # more than MAX_FRAME_BYTES from '$' without a line end
    "bad_line_end",        # the line does not end in '\r\n'
    "no_checksum",         # no '*' in the frame
    "bad_checksum_syntax", # not exactly four upper-case hex digits after '*'
    "crc_mismatch",        # the CRC does not match the payload
    "unknown_type",        # a frame type this protocol does not define
    "bad_fields",          # wrong field count, syntax or value range
    "too_many_beams",      # a SCAN with more beams than the sensor has
    "truncated",           # a frame cut off by the end of the stream
    "bad_part",            # a SCANP that does not continue the scan its parts so far began
)


class ProtocolError(ValueError):
    """A frame that cannot be encoded or decoded; ``reason`` is one of REJECT_REASONS."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------
# CRC and framing
# --------------------------------------------------------------------------

def crc16(payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``payload``.

    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    return binascii.crc_hqx(payload, 0xFFFF)


_TEXT_FORBIDDEN = set(b"$*,")


def _check_text(name: str, value: str, *, allow_empty: bool = False, max_len: int = 64) -> str:
    if not isinstance(value, str):
        raise ProtocolError("bad_fields", f"{name} must be a str, got {type(value).__name__}")
    if not value.isascii():
        raise ProtocolError("bad_fields", f"{name} {value!r} is not ASCII")
    raw = value.encode("ascii")
    if not value and not allow_empty:
        raise ProtocolError("bad_fields", f"{name} must not be empty")
    if len(raw) > max_len:
        raise ProtocolError("bad_fields", f"{name} is longer than {max_len} characters")
    for b in raw:
        if b < 0x20 or b > 0x7E or b in _TEXT_FORBIDDEN:
            raise ProtocolError(
                "bad_fields",
                f"{name} {value!r} holds a character not allowed on the wire "
                "(printable ASCII without '$', '*' and ',')",
            )
    return value


def _check_int(name: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ProtocolError("bad_fields", f"{name} must be an integer, got {value!r}")
    v = int(value)
    if not lo <= v <= hi:
        raise ProtocolError("bad_fields", f"{name} = {v} is outside {lo}..{hi}")
    return v


def encode_frame(frame_type: str, fields: Iterable) -> bytes:
    """One frame ``$TYPE,f1,...*CCCC\\r\\n`` from already-validated fields.

    Integers are written in canonical decimal (no sign for >= 0, no leading
    zeros); strings as they are. Use the typed encoders for validation.
    """
    parts = [frame_type]
    for f in fields:
        if isinstance(f, (bool,)):
            raise ProtocolError("bad_fields", "booleans are not wire values")
        parts.append(str(int(f)) if isinstance(f, (int, np.integer)) else str(f))
    payload = ",".join(parts).encode("ascii")
    if b"$" in payload or b"*" in payload or any(b < 0x20 or b > 0x7E for b in payload):
        raise ProtocolError("bad_fields", f"payload {payload[:40]!r} holds a forbidden byte")
    line = b"$" + payload + b"*" + b"%04X" % crc16(payload) + b"\r\n"
    if len(line) > MAX_FRAME_BYTES:
        raise ProtocolError("too_long", f"frame of {len(line)} bytes exceeds {MAX_FRAME_BYTES}")
    return line


# --------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class IdentityFrame:
    """``$ID``: who the device is and its beam layout.

    Beam ``i`` looks at ``first_beam_mdeg + i * step_mdeg`` milli-degrees in
    the sensor frame (beam 0 rightmost, counter-clockwise positive).
    """

    model: str
    firmware: str
    protocol: int
    n_beams: int
    first_beam_mdeg: int
    step_mdeg: int
    scan_period_ms: int

    TYPE = "ID"

    def validate(self) -> "IdentityFrame":
        _check_text("model", self.model, max_len=32)
        _check_text("firmware", self.firmware, max_len=32)
        _check_int("protocol", self.protocol, 1, 999)
        _check_int("n_beams", self.n_beams, 1, MAX_BEAMS)
        _check_int("first_beam_mdeg", self.first_beam_mdeg, -360000, 360000)
        _check_int("step_mdeg", self.step_mdeg, 1, 360000)
        _check_int("scan_period_ms", self.scan_period_ms, 1, 60000)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("ID", (self.model, self.firmware, self.protocol, self.n_beams,
                                   self.first_beam_mdeg, self.step_mdeg, self.scan_period_ms))

    @property
    def beam_angles_rad(self) -> np.ndarray:
        """(n_beams,) beam angles in the sensor frame, radians."""
        mdeg = self.first_beam_mdeg + self.step_mdeg * np.arange(self.n_beams)
        return np.deg2rad(mdeg / 1000.0)

    @property
    def scan_period_s(self) -> float:
        return self.scan_period_ms / 1000.0


@dataclass(frozen=True)
class ScanFrame:
    """``$SCAN``: one whole scan. ``ranges_mm[i]`` is beam i, 0 = no return."""

    seq: int
    t_ms: int
    ranges_mm: tuple

    TYPE = "SCAN"

    def __post_init__(self):
        object.__setattr__(self, "ranges_mm", tuple(self.ranges_mm))

    def validate(self) -> "ScanFrame":
        _check_int("seq", self.seq, 0, _U32)
        _check_int("t_ms", self.t_ms, 0, _U32)
        if not self.ranges_mm:
            raise ProtocolError("bad_fields", "a scan needs at least one range")
        for i, r in enumerate(self.ranges_mm):
            _check_int(f"range[{i}]", r, 0, MAX_RANGE_MM)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("SCAN", (self.seq, self.t_ms, *self.ranges_mm))

    @property
    def n_beams(self) -> int:
        return len(self.ranges_mm)

    def ranges_cm(self) -> np.ndarray:
        """(n_beams,) ranges in cm, NaN for "no return"."""
        r = np.asarray(self.ranges_mm, dtype=float)
        out = r / 10.0
        out[r == NO_RETURN_MM] = np.nan
        return out


@dataclass(frozen=True)
class ScanPartFrame:
    """``$SCANP``: beams ``first .. first + len(ranges_mm) - 1`` of a scan of
    ``total`` beams, for a scan too wide for one frame. The decoder joins the
    parts of one scan (in order, same ``seq``, ``t_ms`` and ``total``) into a
    :class:`ScanFrame`."""

    seq: int
    t_ms: int
    first: int
    total: int
    ranges_mm: tuple

    TYPE = "SCANP"

    def __post_init__(self):
        object.__setattr__(self, "ranges_mm", tuple(self.ranges_mm))

    def validate(self) -> "ScanPartFrame":
        _check_int("seq", self.seq, 0, _U32)
        _check_int("t_ms", self.t_ms, 0, _U32)
        _check_int("total", self.total, 1, MAX_BEAMS)
        _check_int("first", self.first, 0, self.total - 1)
        if not self.ranges_mm or self.first + len(self.ranges_mm) > self.total:
            raise ProtocolError("bad_fields", f"a part of {len(self.ranges_mm)} ranges from beam "
                                f"{self.first} does not fit a scan of {self.total}")
        for i, r in enumerate(self.ranges_mm):
            _check_int(f"range[{self.first + i}]", r, 0, MAX_RANGE_MM)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("SCANP", (self.seq, self.t_ms, self.first, self.total, *self.ranges_mm))


@dataclass(frozen=True)
class OdometryFrame:
    """``$ODO``: the robot's pose from wheel odometry at device time ``t_ms``.

    ``theta_mdeg`` may be unwrapped (any value); receivers interpolate on the
    shortest arc.
    """

    t_ms: int
    x_mm: int
    y_mm: int
    theta_mdeg: int
    left_ticks: int
    right_ticks: int

    TYPE = "ODO"

    def validate(self) -> "OdometryFrame":
        _check_int("t_ms", self.t_ms, 0, _U32)
        for name in ("x_mm", "y_mm", "theta_mdeg", "left_ticks", "right_ticks"):
            _check_int(name, getattr(self, name), -_I32, _I32)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("ODO", (self.t_ms, self.x_mm, self.y_mm, self.theta_mdeg,
                                    self.left_ticks, self.right_ticks))


@dataclass(frozen=True)
class AckFrame:
    """``$ACK``: the device's answer to a command: ``OK`` or ``ERR`` and a message."""

    command: str
    ok: bool
    message: str = ""

    TYPE = "ACK"

    def validate(self) -> "AckFrame":
        if not isinstance(self.command, str) or not re.fullmatch(r"[A-Z]{1,16}", self.command):
            raise ProtocolError("bad_fields", f"ACK command {self.command!r} must be 1-16 upper-case letters")
        _check_text("message", self.message, allow_empty=True, max_len=200)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("ACK", (self.command, "OK" if self.ok else "ERR", self.message))


@dataclass(frozen=True)
class CommandFrame:
    """``$CMD``: a host -> device command, ``name`` in :data:`COMMANDS`."""

    name: str
    args: tuple = ()

    TYPE = "CMD"

    def __post_init__(self):
        object.__setattr__(self, "args", tuple(self.args))

    def validate(self) -> "CommandFrame":
        if self.name not in COMMANDS:
            raise ProtocolError("bad_fields", f"unknown command {self.name!r} "
                                f"(known: {', '.join(COMMANDS)})")
        if len(self.args) != COMMANDS[self.name]:
            raise ProtocolError("bad_fields", f"command {self.name} takes {COMMANDS[self.name]} "
                                f"argument(s), got {len(self.args)}")
        lo_hi = {
            "RATE": [(10, 60000)],
            "DRIVE": [(-10000, 10000), (-3600000, 3600000)],
            "PLATE": [(0, 10000)],
        }.get(self.name, [])
        for i, (a, (lo, hi)) in enumerate(zip(self.args, lo_hi)):
            _check_int(f"{self.name} argument {i + 1}", a, lo, hi)
        return self

    def encode(self) -> bytes:
        self.validate()
        return encode_frame("CMD", (self.name, *self.args))


Frame = IdentityFrame | ScanFrame | OdometryFrame | AckFrame | CommandFrame


# -- encoders ---------------------------------------------------------------

def ranges_mm_from_cm(ranges_cm) -> list[int]:
    """Wire ranges from cm (NaN, inf or <= 0 -> 0 = no return; rounded to mm)."""
    r = np.asarray(ranges_cm, dtype=float)
    mm = np.where(np.isfinite(r) & (r > 0), np.rint(r * 10.0), NO_RETURN_MM)
    mm = np.clip(mm, 0, MAX_RANGE_MM)
    # a range that rounds to 0 mm would read as "no return": keep it at 1 mm
    mm = np.where(np.isfinite(r) & (r > 0) & (mm == 0), 1, mm)
    return [int(v) for v in mm]


def encode_identity(model="PB9-01", firmware="1.0", n_beams=91, first_beam_mdeg=-80100,
                    step_mdeg=1780, scan_period_ms=160, protocol=PROTOCOL_VERSION) -> bytes:
    return IdentityFrame(model, firmware, protocol, n_beams, first_beam_mdeg, step_mdeg,
                         scan_period_ms).encode()


def encode_scan(seq: int, t_ms: int, ranges_mm) -> bytes:
    return ScanFrame(seq, t_ms, tuple(ranges_mm)).encode()


def encode_scan_frames(seq: int, t_ms: int, ranges_mm) -> bytes:
    """One scan as one ``$SCAN`` where it fits a frame, else as ``$SCANP`` parts
    of at most :data:`PART_BEAMS` beams, in order."""
    r = tuple(ranges_mm)
    # every beam takes at least two bytes (a digit and a comma): a scan wider
    # than half a frame cannot fit one, and trying would encode it in vain
    if 2 * len(r) <= MAX_FRAME_BYTES:
        try:
            return encode_scan(seq, t_ms, r)
        except ProtocolError as exc:
            if exc.reason != "too_long":
                raise
    return b"".join(ScanPartFrame(seq, t_ms, k, len(r), r[k:k + PART_BEAMS]).encode()
                    for k in range(0, len(r), PART_BEAMS))


def encode_odometry(t_ms, x_mm, y_mm, theta_mdeg, left_ticks=0, right_ticks=0) -> bytes:
    return OdometryFrame(t_ms, x_mm, y_mm, theta_mdeg, left_ticks, right_ticks).encode()


def encode_ack(command: str, ok: bool = True, message: str = "") -> bytes:
    return AckFrame(command, ok, message).encode()


def encode_command(name: str, *args: int) -> bytes:
    return CommandFrame(name, args).encode()


def cmd_start() -> bytes:
    return encode_command("START")


def cmd_stop() -> bytes:
    return encode_command("STOP")


def cmd_once() -> bytes:
    return encode_command("ONCE")


def cmd_rate(period_ms: int) -> bytes:
    return encode_command("RATE", period_ms)


def cmd_identify() -> bytes:
    return encode_command("IDENT")


def cmd_drive(v_mm_s: int, omega_mdeg_s: int) -> bytes:
    return encode_command("DRIVE", v_mm_s, omega_mdeg_s)


def cmd_halt() -> bytes:
    return encode_command("HALT")


def cmd_plate(distance_mm: int) -> bytes:
    return encode_command("PLATE", distance_mm)


# --------------------------------------------------------------------------
# Strict field parsing
# --------------------------------------------------------------------------

_UINT = rb"(?:0|[1-9][0-9]{0,9})"
_INT = rb"(?:0|-?[1-9][0-9]{0,9})"
_TEXT = rb"[\x20-\x23\x25-\x29\x2b\x2d-\x7e]"  # printable ASCII without $ * ,
_FIELD_RE = {
    b"SCAN": re.compile(rb"(%s),(%s)((?:,(?:0|[1-9][0-9]{0,4}))+)" % (_UINT, _UINT)),
    b"SCANP": re.compile(rb"(%s),(%s),(%s),(%s)((?:,(?:0|[1-9][0-9]{0,4}))+)" % ((_UINT,) * 4)),
    b"ODO": re.compile(rb"(%s),(%s),(%s),(%s),(%s),(%s)" % (_UINT, _INT, _INT, _INT, _INT, _INT)),
    b"ID": re.compile(rb"(%s{1,32}),(%s{1,32}),(%s),(%s),(%s),(%s),(%s)"
                      % (_TEXT, _TEXT, _UINT, _UINT, _INT, _UINT, _UINT)),
    b"ACK": re.compile(rb"([A-Z]{1,16}),(OK|ERR),(%s{0,200})" % _TEXT),
    b"CMD": re.compile(rb"([A-Z]{1,16})((?:,%s)*)" % _INT),
}


def _parse_payload(payload: bytes, max_beams: int = MAX_BEAMS) -> Frame:
    comma = payload.find(b",")
    ftype = payload if comma < 0 else payload[:comma]
    rx = _FIELD_RE.get(ftype)
    if rx is None:
        raise ProtocolError("unknown_type", f"unknown frame type {ftype[:16]!r}")
    m = rx.fullmatch(payload, comma + 1) if comma >= 0 else None
    if m is None:
        raise ProtocolError("bad_fields", f"{ftype.decode()} frame: fields do not parse")
    try:
        # the hot paths check ranges directly (the regex already fixed the syntax)
        if ftype == b"SCAN":
            ranges = tuple(map(int, m.group(3)[1:].split(b",")))
            seq, t = int(m.group(1)), int(m.group(2))
            if seq > _U32 or t > _U32 or max(ranges) > MAX_RANGE_MM:
                ScanFrame(seq, t, ranges).validate()  # raises with the field named
            if len(ranges) > max_beams:
                raise ProtocolError("too_many_beams", f"SCAN frame: {len(ranges)} beams, "
                                    f"more than the sensor's {max_beams}")
            return ScanFrame(seq, t, ranges)
        elif ftype == b"SCANP":
            seq, t, first, total = map(int, m.groups()[:4])
            frame = ScanPartFrame(seq, t, first, total, tuple(map(int, m.group(5)[1:].split(b","))))
            frame.validate()
            if total > max_beams:
                raise ProtocolError("too_many_beams", f"SCANP frame: a scan of {total} beams, "
                                    f"more than the sensor's {max_beams}")
            return frame
        elif ftype == b"ODO":
            v = tuple(map(int, m.groups()))
            if v[0] > _U32 or max(v[1:]) > _I32 or min(v[1:]) < -_I32:
                OdometryFrame(*v).validate()
            return OdometryFrame(*v)
        elif ftype == b"ID":
            g = m.groups()
            frame = IdentityFrame(g[0].decode(), g[1].decode(), *map(int, g[2:]))
        elif ftype == b"ACK":
            frame = AckFrame(m.group(1).decode(), m.group(2) == b"OK", m.group(3).decode())
        else:
            args = tuple(map(int, m.group(2)[1:].split(b","))) if m.group(2) else ()
            frame = CommandFrame(m.group(1).decode(), args)
        frame.validate()
    except ProtocolError as exc:
        if exc.reason == "too_many_beams":
            raise
        raise ProtocolError("bad_fields", f"{ftype.decode()} frame: {exc}") from None
    return frame


_HEX4 = re.compile(rb"[0-9A-F]{4}")


def parse_frame(line: bytes, max_beams: int = MAX_BEAMS) -> Frame:
    """Decode one complete frame ``$...*CCCC\\r`` or ``$...*CCCC\\r\\n``.

    A ``SCAN`` with more than ``max_beams`` beams is rejected (``too_many_beams``).

    Raises
    ------
    ProtocolError
        With ``reason`` one of :data:`REJECT_REASONS`.
    """
    if line.endswith(b"\n"):
        line = line[:-1]
    if not line.startswith(b"$"):
        raise ProtocolError("no_start", "frame does not start with '$'")
    if len(line) + 1 > MAX_FRAME_BYTES:
        raise ProtocolError("too_long", f"frame longer than {MAX_FRAME_BYTES} bytes")
    if not line.endswith(b"\r"):
        raise ProtocolError("bad_line_end", "frame does not end in '\\r\\n'")
    star = line.find(b"*")
    if star < 0:
        raise ProtocolError("no_checksum", "frame has no '*' before its checksum")
    crc_text = line[star + 1:-1]
    if _HEX4.fullmatch(crc_text) is None:
        raise ProtocolError("bad_checksum_syntax",
                            f"checksum {crc_text[:8]!r} is not 4 upper-case hex digits")
    payload = line[1:star]
    if crc16(payload) != int(crc_text, 16):
        raise ProtocolError("crc_mismatch",
                            f"checksum {crc_text.decode()} does not match payload "
                            f"(computed {crc16(payload):04X})")
    return _parse_payload(payload, max_beams)


# --------------------------------------------------------------------------
# Streaming decoder
# --------------------------------------------------------------------------

@dataclass
class DecoderStats:
    """What a :class:`FrameDecoder` has seen.

    Attributes
    ----------
    bytes_in : int
        Bytes fed.
    frames : Counter
        Valid frames by type (``"SCAN"``, ``"ODO"``, ...).
    rejected : Counter
        Rejected lines by reason (:data:`REJECT_REASONS`).
    garbage_bytes : int
        Bytes outside any frame (noise before a ``$``, lines without ``$``).
    """

    bytes_in: int = 0
    frames: collections.Counter = field(default_factory=collections.Counter)
    rejected: collections.Counter = field(default_factory=collections.Counter)
    garbage_bytes: int = 0

    @property
    def bad_frames(self) -> int:
        return sum(self.rejected.values())

    @property
    def good_frames(self) -> int:
        return sum(self.frames.values())

    def as_dict(self) -> dict:
        return {
            "bytes_in": self.bytes_in,
            "frames": dict(sorted(self.frames.items())),
            "rejected": dict(sorted(self.rejected.items())),
            "garbage_bytes": self.garbage_bytes,
            "bad_frames": self.bad_frames,
        }


@dataclass(frozen=True)
class Rejection:
    """One rejected line: why, a message, and its first bytes."""

    reason: str
    message: str
    head: bytes


class FrameDecoder:
    """Bytes in, frames out; no I/O, any chunking, bounded memory.

    Rules (``docs/protocol.md``): a line ends at ``\\n``; the frame candidate
    is the part of the line from its last ``$`` (frames hold no ``$``), and
    bytes before it are noise. A candidate longer than
    :data:`MAX_FRAME_BYTES` is dropped as ``too_long`` and the rest of it is
    skipped up to the next ``$`` or ``\\n``. A line without ``$`` counts once
    as ``no_start``; empty lines (``\\n`` or ``\\r\\n``) are ignored.

    A ``SCAN`` with more beams than the sensor has is rejected as
    ``too_many_beams``: the limit is the beam count of the last ``ID`` frame
    decoded, and until one is seen, that of the configured sensor.

    Parameters
    ----------
    on_reject : callable(Rejection) or None
        Called for every rejected line (for diagnostics).
    keep_rejections : int
        How many recent rejections :attr:`recent_rejections` keeps.
    spec : SensorSpec, optional
        The configured sensor (its ``n_beams``); the PB9-01 by default.
    max_beams : int, optional
        The beam limit itself, instead of ``spec.n_beams``.
    """

    def __init__(self, on_reject: Callable[[Rejection], None] | None = None,
                 keep_rejections: int = 32, *, spec=None, max_beams: int | None = None):
        if max_beams is None:
            max_beams = (PB9_01 if spec is None else spec).n_beams
        if not 1 <= int(max_beams) <= MAX_BEAMS:
            raise ValueError(f"max_beams must be within 1..{MAX_BEAMS}, got {max_beams!r}")
        #: the sensor's beam count: the limit until an ``ID`` frame gives the device's
        self.spec_beams = int(max_beams)
        self.max_beams = self.spec_beams
        self.stats = DecoderStats()
        self.on_reject = on_reject
        self.recent_rejections: collections.deque[Rejection] = collections.deque(maxlen=keep_rejections)
        self._cand = bytearray()   # current frame candidate, from its '$'
        self._in_cand = False
        self._noise = 0            # bytes of the current line outside any candidate
        self._noise_is_cr = False  # ... and they are a single '\r' so far
        self._noise_head = b""     # the first bytes of that noise, for messages
        self._line_rejected = False  # the line already counted a rejection (too_long)
        self._part: tuple | None = None  # (seq, t_ms, total, ranges so far) of a scan in parts

    # -- state (for replay checkpoints) ------------------------------------
    def get_state(self) -> tuple:
        """The decoder's position inside a line and a scan in parts (stats excluded)."""
        return (bytes(self._cand), self._in_cand, self._noise, self._noise_is_cr,
                self._noise_head, self._line_rejected, self.max_beams, self._part)

    def set_state(self, state: tuple) -> None:
        (cand, self._in_cand, self._noise, self._noise_is_cr, self._noise_head,
         self._line_rejected, self.max_beams) = state[:7]
        self._part = state[7] if len(state) > 7 else None
        self._cand = bytearray(cand)

    def _join(self, part: ScanPartFrame):
        """A ``SCANP``: the whole :class:`ScanFrame` once its last part came, else None."""
        p = self._part
        if part.first == 0:
            if p is not None:
                self._reject("bad_part", f"scan {p[0]} ended after {len(p[3])} of {p[2]} beams",
                             b"$SCANP")
            p = (part.seq, part.t_ms, part.total, ())
        elif p is None or (p[0], p[1], p[2], len(p[3])) != (part.seq, part.t_ms, part.total, part.first):
            self._part = None
            self._reject("bad_part", f"SCANP of scan {part.seq} from beam {part.first} continues "
                         "no scan begun before it", b"$SCANP")
            return None
        ranges = p[3] + part.ranges_mm
        if len(ranges) < part.total:
            self._part = (p[0], p[1], p[2], ranges)
            return None
        self._part = None
        return ScanFrame(part.seq, part.t_ms, ranges)

    # -- decoding ----------------------------------------------------------
    def _reject(self, reason: str, message: str, head: bytes) -> None:
        self.stats.rejected[reason] += 1
        r = Rejection(reason, message, bytes(head[:80]))
        self.recent_rejections.append(r)
        if self.on_reject is not None:
            self.on_reject(r)

    def _add_noise(self, data) -> None:
        n = len(data)
        if n:
            self._noise_is_cr = self._noise == 0 and data == b"\r"
            if len(self._noise_head) < 80:
                self._noise_head += bytes(data[:80 - len(self._noise_head)])
            self._noise += n

    def _extend(self, seg: bytes) -> None:
        """Append bytes to the current candidate, enforcing the length bound."""
        room = MAX_FRAME_BYTES - 1 - len(self._cand)  # the '\n' is the last byte
        if len(seg) <= room:
            self._cand += seg
            return
        head = bytes(self._cand[:80])
        self._add_noise(bytes(self._cand) + seg)
        self._cand.clear()
        self._in_cand = False
        self._line_rejected = True
        self._reject("too_long", f"frame longer than {MAX_FRAME_BYTES} bytes", head)

    def _segment(self, seg: bytes) -> None:
        """Bytes of one line (no '\\n') in arrival order.

        Every '$' starts a new candidate and ends the one before it as noise;
        each candidate is held to the length bound on its own, so the counts
        do not depend on where the chunks were cut.
        """
        pos = 0
        while True:
            d = seg.find(b"$", pos)
            part = seg[pos:] if d < 0 else seg[pos:d]
            if self._in_cand:
                if part:
                    self._extend(part)
            elif part:  # noise, or the rest of an over-long candidate
                self._add_noise(part)
            if d < 0:
                return
            if self._in_cand:  # a new '$' ends the candidate: frames hold no '$'
                self._add_noise(self._cand)
                self._cand.clear()
            self._in_cand = True
            self._cand += b"$"
            pos = d + 1

    def _finish_line(self, out: list | None) -> None:
        if self._in_cand:
            cand = bytes(self._cand)
            if out is None:
                self._reject("truncated", "frame cut off by the end of the stream", cand)
                self._add_noise(cand)
            else:
                try:
                    frame = parse_frame(cand, self.max_beams)
                except ProtocolError as exc:
                    self._reject(exc.reason, str(exc), cand)
                else:
                    if isinstance(frame, ScanPartFrame):
                        frame = self._join(frame)
                    if isinstance(frame, IdentityFrame):
                        self.max_beams = frame.n_beams  # the device's own layout from now on
                    if frame is not None:
                        self.stats.frames[frame.TYPE] += 1
                        out.append(frame)
            self.stats.garbage_bytes += self._noise
        elif self._line_rejected:
            self.stats.garbage_bytes += self._noise
        elif self._noise and not self._noise_is_cr:  # empty lines are no noise
            self._reject("no_start", "line without '$'", self._noise_head)
            self.stats.garbage_bytes += self._noise
        self._cand.clear()
        self._in_cand = False
        self._noise = 0
        self._noise_is_cr = False
        self._noise_head = b""
        self._line_rejected = False

    def feed(self, data: bytes) -> list[Frame]:
        """Decode a chunk of bytes; returns the frames it completes, in order."""
        data = bytes(data)
        self.stats.bytes_in += len(data)
        out: list[Frame] = []
        pos = 0
        n = len(data)
        while pos < n:
            nl = data.find(b"\n", pos)
            end = n if nl < 0 else nl
            if end > pos:
                self._segment(data[pos:end])
            if nl < 0:
                break
            self._finish_line(out)
            pos = nl + 1
        return out

    def end_of_stream(self) -> None:
        """The stream ended (disconnect, end of log): a pending frame is ``truncated``.

        A pending line without ``$`` counts as ``no_start``; a scan whose
        parts stopped short, as ``truncated``.
        """
        self._finish_line(None)
        if self._part is not None:
            p, self._part = self._part, None
            self._reject("truncated", f"scan {p[0]} cut off after {len(p[3])} of {p[2]} beams",
                         b"$SCANP")


def decode_all(data: bytes, **decoder_kw) -> tuple[list[Frame], DecoderStats]:
    """Decode a whole byte string (convenience for tests and tools)."""
    dec = FrameDecoder(**decoder_kw)
    frames = dec.feed(data)
    dec.end_of_stream()
    return frames, dec.stats
