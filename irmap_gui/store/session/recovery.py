"""Salvaging a damaged or truncated session: at least the raw log up to the damage."""

from __future__ import annotations

import binascii
import dataclasses
import mmap
import os
import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from irmap_gui.store.session.archive import (_CHUNK, _READ_ERRORS, _describe, _limit_for,
                                             _parse_json, _read_member, _read_npy)
from irmap_gui.store.session.loaders import _manifest_from_json
from irmap_gui.store.session.model import (
    M_CALIBRATION, M_CORRECTED, M_COUNTS, M_GRID, M_LOG, M_LOG_ODDS, M_MANIFEST, M_SENSOR,
    M_SETTINGS, M_TRAJECTORY, M_VIEW, MAX_LOG_BYTES, MAX_MEMBERS, MAX_TOTAL_BYTES, MEMBERS_V1, REQUIRED_V1, Manifest,
    Session, SessionError,
    _check_json_value, _check_trajectory, _validate_grid_frame)

@dataclass(eq=False)
class RecoveredSession:
    """What could be read from a damaged session; None where a part was lost.

    Attributes
    ----------
    log_bytes : bytes or None
        The raw log, or its first part up to the damage (cut at a line end).
    log_complete : bool
        The whole log was recovered and its CRC matched.
    manifest, scan_index, settings, calibration, view :
        As in :class:`Session`, or None.
    grid_frame : (cell_cm, x0_cm, y0_cm) or None
    log_odds, counts, trajectory : ndarray or None
    corrected_trajectory : ndarray or None
        The poses the map was made at (a session mapped with a pose stage).
    sensor : dict or None
        The sensor profile (validated); None when the session held none
        (a PB9-01 session) or it was lost (``problems`` then says so).
    lost_parts : list of str
        Optional members the file had that could not be recovered (then
        :meth:`session` gives None: the session would not be what was saved).
    directory_whole : bool
        The archive's directory was read, names only a session's members, and
        each of them was recovered intact. Without it, :meth:`session` also
        asks for the view (the member written last): a file cut short may
        have lost members nobody names any more.
    """

    log_bytes: bytes | None = None
    log_complete: bool = False
    manifest: Manifest | None = None
    scan_index: int | None = None
    settings: dict | None = None
    calibration: dict | None = None
    grid_frame: tuple | None = None
    log_odds: np.ndarray | None = None
    counts: np.ndarray | None = None
    trajectory: np.ndarray | None = None
    view: dict | None = None
    corrected_trajectory: np.ndarray | None = None
    sensor: dict | None = None
    lost_parts: list = dataclasses.field(default_factory=list)
    directory_whole: bool = False

    def session(self) -> Session | None:
        """A complete, validated Session if every required part survived, else None."""
        need = (self.log_bytes, self.manifest, self.settings, self.grid_frame,
                self.log_odds, self.counts, self.trajectory)
        if any(v is None for v in need) or not self.log_complete or self.lost_parts:
            return None
        if not self.directory_whole and self.view is None:
            # no directory to say what the file held: only its last member (the view,
            # always written last) shows that nothing after it was cut off
            return None
        s = Session(log_bytes=self.log_bytes, log_odds=self.log_odds, counts=self.counts,
                    cell_cm=self.grid_frame[0], x0_cm=self.grid_frame[1],
                    y0_cm=self.grid_frame[2], trajectory=self.trajectory,
                    scan_index=self.scan_index or 0, settings=self.settings,
                    calibration=self.calibration, view=self.view or {},
                    manifest=self.manifest, corrected_trajectory=self.corrected_trajectory,
                    sensor=self.sensor)
        try:
            s.validate()
        except SessionError:
            return None
        return s


_LOCAL_HEADER = struct.Struct("<4sHHHHHIIIHH")
_LOCAL_SIG = b"PK\x03\x04"
_CENTRAL_SIG = b"PK\x01\x02"
_LOG_START = b"#irlog "


def _cap(name: str) -> int:
    """The member's size limit (the log's read here, so a test can lower it)."""
    return MAX_LOG_BYTES if name == M_LOG else _limit_for(name)


def _inflate(buf, start: int, end: int, limit: int) -> tuple[bytes, bool, bool]:
    """Inflate raw deflate data from ``buf[start:end]``, at most ``limit`` bytes.

    Fed in bounded chunks, so memory follows the bytes the stream really
    gives, never a size some header claims. Returns (data, ended, over_limit).
    """
    d = zlib.decompressobj(-15)
    out = bytearray()
    pos = start
    try:
        while pos < end and not d.eof:
            chunk = buf[pos:min(pos + _CHUNK, end)]
            pos += len(chunk)
            while chunk and not d.eof:
                if len(out) > limit:
                    return bytes(out[:limit]), False, True
                out += d.decompress(chunk, limit + 1 - len(out))
                chunk = d.unconsumed_tail
    except zlib.error:
        return bytes(out[:limit]), False, False
    if len(out) > limit:
        return bytes(out[:limit]), False, True
    return bytes(out), d.eof, False


def _extract(buf, data_start: int, method: int, csize: int, usize: int,
             limit: int) -> tuple[bytes, bool, bool]:
    """(data, complete, over_limit) of a member whose data starts at ``data_start``."""
    want = min(usize, limit)
    if method == zipfile.ZIP_STORED:
        n = min(csize, usize, limit, max(len(buf) - data_start, 0))
        data = bytes(buf[data_start:data_start + n])
        return data, n == usize == csize, usize > limit
    data, ended, over = _inflate(buf, data_start, min(len(buf), data_start + csize), want)
    return data, ended and len(data) == usize, over or usize > limit


def _crc(data) -> int:
    return binascii.crc32(data) & 0xFFFFFFFF


def _scan_local_members(buf):
    """Yield (name, data, complete, crc_ok, over_limit) from the local headers in order.

    Used when the central directory at the end is lost (a truncated file): the
    local header before each member still says its name, method and sizes.
    What a header claims is capped at the member's size limit.
    """
    pos = 0
    n = len(buf)
    while True:
        pos = buf.find(_LOCAL_SIG, pos)
        if pos < 0 or pos + _LOCAL_HEADER.size > n:
            return
        (_, _, flags, method, _, _, crc, csize, usize,
         nlen, elen) = _LOCAL_HEADER.unpack_from(buf, pos)
        start = pos + _LOCAL_HEADER.size
        name_b = bytes(buf[start:start + nlen])
        data_start = start + nlen + elen
        try:
            name = name_b.decode("utf-8" if flags & 0x800 else "cp437")
        except UnicodeDecodeError:
            pos += 4
            continue
        if name not in MEMBERS_V1 or method not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            pos += 4
            continue
        if csize == 0xFFFFFFFF or usize == 0xFFFFFFFF:  # zip64: sizes in the extra field
            extra = bytes(buf[start + nlen:data_start])
            if len(extra) >= 20 and extra[:2] == b"\x01\x00":
                usize, csize = struct.unpack_from("<QQ", extra, 4)
        data, complete, over = _extract(buf, data_start, method, csize, usize,
                                        _cap(name))
        crc_ok = complete and _crc(data) == crc
        yield name, data, complete, crc_ok, over
        used = csize if method == zipfile.ZIP_STORED else 0
        pos = data_start + max(used, 1) if crc_ok else pos + 4


def _by_directory_entry(buf, info: zipfile.ZipInfo) -> bytes | None:
    """A member read from where its central directory entry says it is.

    For when its local header is damaged (a flipped bit in its signature, name
    or lengths): the directory still gives the header's offset, the sizes and
    the CRC. The data start is tried at every place the header could put it
    (and, for the log, where the log's own first line is); only data that
    matches the stored CRC is returned.
    """
    limit = _cap(info.filename)
    if info.file_size > limit or info.compress_type not in (zipfile.ZIP_STORED,
                                                             zipfile.ZIP_DEFLATED):
        return None
    off = info.header_offset
    base = off + _LOCAL_HEADER.size + len(info.filename.encode("utf-8"))
    starts = [base, base + len(info.extra), base + 20, base + 24, base + 28]
    if off + _LOCAL_HEADER.size <= len(buf):
        nlen, elen = struct.unpack_from("<HH", buf, off + 26)
        starts += [off + _LOCAL_HEADER.size + nlen + elen, base + elen]
    if info.filename == M_LOG:
        window = bytes(buf[off:off + _LOCAL_HEADER.size + 0x20000])
        at = window.find(_LOG_START)
        if at >= 0:
            starts.append(off + at)
    seen = set()
    for start in starts:
        if start in seen or start < 0 or start >= len(buf) + (info.file_size == 0):
            continue
        seen.add(start)
        data, complete, _ = _extract(buf, start, info.compress_type, info.compress_size,
                                     info.file_size, limit)
        if complete and _crc(data) == info.CRC:
            return data
    return None


def _log_by_first_line(buf, known: list[tuple[int, int]]) -> tuple[bytes | None, bool]:
    """The log found by its own first line ``#irlog``, when no header leads to it.

    The log is stored, not deflated, and its records escape every control
    byte, so it runs from ``#irlog`` to the next zip signature (or the end of
    the file). ``known`` holds (size, CRC) pairs from any header seen: data of
    such a size with that CRC is the whole log.
    """
    at = buf.find(_LOG_START)
    while at >= 0:
        end = len(buf)
        for sig in (_LOCAL_SIG, _CENTRAL_SIG):
            nxt = buf.find(sig, at, min(end, at + MAX_LOG_BYTES + 1))
            if nxt >= 0:
                end = min(end, nxt)
        end = min(end, at + MAX_LOG_BYTES)
        for size, crc in known:
            if 0 < size <= MAX_LOG_BYTES and at + size <= len(buf):
                data = bytes(buf[at:at + size])
                if _crc(data) == crc:
                    return data, True
        if end > at:
            return bytes(buf[at:end]), False
        at = buf.find(_LOG_START, at + 1)
    return None, False


def _map(f, size: int):
    """The file's bytes without reading them into memory (a read-only map)."""
    if size == 0:
        return b""
    try:
        return mmap.mmap(f.fileno(), min(size, MAX_TOTAL_BYTES + (1 << 20)),
                         access=mmap.ACCESS_READ)
    except (OSError, ValueError):
        # no mmap here (a pipe, an odd file system): read it, bounded by the file
        f.seek(0)
        return f.read(min(size, MAX_TOTAL_BYTES + (1 << 20)))


_END_SIG = b"PK\x05\x06"


def _directory_entry_count(buf) -> int | None:
    """The number of members the archive's end record names (None: no end record)."""
    at = buf.rfind(_END_SIG, max(0, len(buf) - 22 - 0xFFFF))
    if at < 0 or at + 22 > len(buf):
        return None
    return struct.unpack_from("<H", buf, at + 10)[0]


def recover_session(path) -> tuple[RecoveredSession, list[str]]:
    """Salvage what can be read from a damaged or truncated session.

    Uses every source of truth the file still has: the archive's central
    directory (offsets, sizes, CRCs), the members' local headers, and for the
    raw log its own first line ``#irlog``. A member counts as intact only when
    its bytes match a stored CRC. The raw log comes back whole if it is
    intact, else up to the damage, cut at the last complete line. Inflation
    stops at the members' size limits whatever a header claims, and the file
    is mapped, not read, so memory follows what the file really holds.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (RecoveredSession, list of str)
        The parts recovered, and one message per problem found (each naming
        the file and the member). ``RecoveredSession.session()`` gives a full
        Session when nothing required was lost.

    Raises
    ------
    OSError
        The file cannot be read at all.
    """
    path = Path(path)
    problems: list[str] = []
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_TOTAL_BYTES + (1 << 20):
            problems.append(str(SessionError(path, f"larger than any session "
                                             f"({MAX_TOTAL_BYTES} bytes); read its start only")))
        buf = _map(f, size)
        try:
            return _recover(path, f, buf, problems)
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()


def _recover(path, f, buf, problems) -> tuple[RecoveredSession, list[str]]:
    pieces: dict[str, tuple[bytes, bool]] = {}  # name -> (data, intact)
    declared: set[str] = set()                   # members the file names, intact or not
    known_log: list[tuple[int, int]] = []        # (size, CRC) of the log from any header
    # the directory was read and names exactly what it should, every member intact:
    # only then does it say for sure which members the file holds
    directory_whole = False
    try:
        f.seek(0)
        with zipfile.ZipFile(f) as zf:
            infos = zf.infolist()
            if len(infos) > MAX_MEMBERS:
                raise zipfile.BadZipFile(f"{len(infos)} members, more than a session holds")
            directory_whole = True
            named = _directory_entry_count(buf)
            if named != len(infos):
                # a damaged length field ends the directory early (zipfile reads no
                # further, silently): the members after it are unknown, not absent
                directory_whole = False
                problems.append(str(SessionError(
                    path, f"archive directory damaged: it names {named} members, "
                    f"{len(infos)} could be read; reading members one by one")))
            for info in infos:
                declared.add(info.filename)
                if info.filename not in MEMBERS_V1 or info.filename in pieces:
                    directory_whole = False  # a damaged name hides which member this was
                    problems.append(str(SessionError(path, "unexpected or repeated member, "
                                                     "ignored", info.filename)))
                    continue
                if info.filename == M_LOG:
                    known_log.append((info.file_size, info.CRC))
                try:
                    pieces[info.filename] = (_read_member(zf, info, path), True)
                except SessionError as exc:
                    data = _by_directory_entry(buf, info)
                    if data is not None:
                        pieces[info.filename] = (data, True)
                        problems.append(str(SessionError(
                            path, "local header damaged; read through the archive directory "
                            "(CRC matches)", info.filename)))
                    else:
                        directory_whole = False
                        problems.append(str(exc))
    except _READ_ERRORS as exc:
        directory_whole = False
        problems.append(str(SessionError(path, f"archive directory unreadable "
                                         f"({_describe(exc)}); reading members one by one")))

    # anything not read intact through the directory: try the local headers
    if not directory_whole or any(n not in pieces for n in (M_MANIFEST, M_LOG)) \
            or len(pieces) < len(REQUIRED_V1):
        for name, data, complete, crc_ok, over in _scan_local_members(buf):
            declared.add(name)
            if name in pieces and pieces[name][1]:
                continue
            if crc_ok:
                pieces[name] = (data, True)
            elif name == M_LOG and len(data) > len(pieces.get(name, (b"", False))[0]):
                pieces[name] = (data, False)
                why = (f"larger than the limit of {_cap(name)} bytes" if over
                       else "cut short" if not complete else "damaged (CRC mismatch)")
                problems.append(str(SessionError(path, f"{why}; recovered {len(data)} bytes",
                                                 name)))

    # the log still not whole: look for its own first line
    if not (M_LOG in pieces and pieces[M_LOG][1]):
        data, intact = _log_by_first_line(buf, known_log)
        if data is not None and (intact or len(data) > len(pieces.get(M_LOG, (b"", 0))[0])):
            pieces[M_LOG] = (data, intact)
            if intact:
                problems.append(str(SessionError(path, "found by its first line; CRC matches",
                                                 M_LOG)))

    out = RecoveredSession()
    if M_LOG in pieces:
        data, intact = pieces[M_LOG]
        if intact:
            out.log_bytes, out.log_complete = bytes(data), True
        else:
            # a damaged log: keep it only up to its last complete line
            cut = data.rfind(b"\n")
            out.log_bytes = data[:cut + 1] if cut >= 0 else b""
    else:
        problems.append(str(SessionError(path, "the raw log could not be recovered", M_LOG)))

    def part(name, fn):
        if name not in pieces or not pieces[name][1]:
            if name in REQUIRED_V1:
                problems.append(str(SessionError(path, "lost", name)))
            return None
        try:
            return fn(pieces[name][0])
        except SessionError as exc:
            problems.append(str(exc))
            return None

    def obj(name):
        def parse(data):
            v = _parse_json(data, path, name)
            if not isinstance(v, dict):
                raise SessionError(path, "must be a JSON object", name)
            _check_json_value(v, path, name)
            return v
        return parse

    def trajectory(name):
        def parse(data):
            t = _read_npy(data, path, name, np.float64, 2)
            _check_trajectory(t, path, name)
            return t
        return parse

    def sensor(data):
        from irmap_gui.core.sensors import SensorProfileError, spec_from_dict

        d = obj(M_SENSOR)(data)
        try:
            spec_from_dict(d, M_SENSOR)
        except SensorProfileError as exc:
            raise SessionError(path, f"invalid sensor profile: {exc}", M_SENSOR) from None
        return d

    mf = part(M_MANIFEST, lambda d: _manifest_from_json(_parse_json(d, path, M_MANIFEST), path))
    if mf is not None:
        out.manifest, out.scan_index = mf
    out.settings = part(M_SETTINGS, obj(M_SETTINGS))
    out.calibration = part(M_CALIBRATION, obj(M_CALIBRATION))
    out.view = part(M_VIEW, obj(M_VIEW))
    out.grid_frame = part(M_GRID, lambda d: _validate_grid_frame(_parse_json(d, path, M_GRID),
                                                                 path))
    out.log_odds = part(M_LOG_ODDS, lambda d: _read_npy(d, path, M_LOG_ODDS, np.float64, 2))
    out.counts = part(M_COUNTS, lambda d: _read_npy(d, path, M_COUNTS, np.uint32, 2))
    out.trajectory = part(M_TRAJECTORY, trajectory(M_TRAJECTORY))
    out.corrected_trajectory = part(M_CORRECTED, trajectory(M_CORRECTED))
    out.sensor = part(M_SENSOR, sensor)
    # an optional part the file had but that did not survive: the session is not
    # whole without it (without its sensor profile it would pass for a PB9-01 one)
    out.directory_whole = directory_whole
    out.lost_parts = sorted(n for n, v in ((M_CALIBRATION, out.calibration), (M_SENSOR, out.sensor),
                                           (M_CORRECTED, out.corrected_trajectory), (M_VIEW, out.view))
                            if n in declared and v is None)
    if (out.log_odds is not None and out.counts is not None
            and out.log_odds.shape != out.counts.shape):
        problems.append(str(SessionError(path, "counts do not match the map's shape", M_COUNTS)))
        out.counts = None
    return out, problems
