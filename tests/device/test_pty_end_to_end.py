"""End to end through real pseudo-terminals and sockets: virtual robot -> serial link -> map."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import serial

from irmap_gui.core.evaluate import evaluate_map
from irmap_gui.core.mapper import Mapper
from irmap_gui.core.spec import PB9_01
from irmap_gui.device import protocol
from irmap_gui.device.assembler import ScanAssembler
from irmap_gui.device.link import SerialLink
from irmap_gui.device.virtual_port import link_target, start_pty, start_tcp
from irmap_gui.device.world import World, ground_truth

N_SCANS = 120


class _Pipeline:
    """What the app does with a link's frames: assemble scans with poses, map them."""

    def __init__(self, n_scans):
        self.asm = ScanAssembler(PB9_01)
        self.mapper = Mapper(spec=PB9_01)
        self.scans = []
        self.acks = []
        self.n_scans = n_scans
        self.done = threading.Event()

    def on_frames(self, frames, host_t_s):
        for f in frames:
            if isinstance(f, protocol.AckFrame):
                self.acks.append(f)
            for scan in self.asm.push(f, host_t_s):
                if scan.pose is not None and len(self.scans) < self.n_scans:
                    self.mapper.step(scan.pose, scan.ranges_cm)
                    self.scans.append(scan)
        if len(self.scans) >= self.n_scans:
            self.done.set()


def _at_most_a_torn_first_and_last_line(stats):
    # Opening a port while the robot streams (and pyserial flushing what was
    # queued) can cut the first line: its tail has no '$'. Closing the port
    # while it streams can cut the last one, which the end of the stream
    # reports as truncated. Nothing else may fail, and each at most once.
    assert stats.bad_frames <= 2, stats.as_dict()
    assert set(stats.rejected) <= {"no_start", "truncated"}, stats.as_dict()
    assert all(n == 1 for n in stats.rejected.values()), stats.as_dict()


def _check_map(pipe):
    world = World.load("lecture_room")
    g = pipe.mapper.grid
    H, W = g.log_odds.shape
    truth = ground_truth(world, [s.pose for s in pipe.scans], H, W, g.cell_cm, g.x0_cm, g.y0_cm)
    r = evaluate_map(g.probability(), truth.occupied, truth.observable, truth.free, truth.visible)
    # the first 120 scans map the lobby C and the door: walls where the world has them
    assert r["n_classed_occupied"] > 200
    assert r["precision"] > 0.8 and r["recall"] > 0.8
    seqs = [s.seq for s in pipe.scans]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost on the way


@pytest.mark.timeout(60)
def test_virtual_robot_to_serial_link_through_a_pty():
    with start_pty("lecture_room", seed=3, speed="max") as robot:
        pipe = _Pipeline(N_SCANS)
        link = SerialLink(robot.path, on_frames=pipe.on_frames)
        try:
            link.require_device()  # it speaks first: then it may be asked
            link.send_command("IDENT")
            assert pipe.done.wait(30), f"only {len(pipe.scans)} scans arrived {pipe.asm.stats} {link.decoder.stats} {robot.error!r}"
        finally:
            link.close()
        assert robot.error is None
    assert any(a.command == "IDENT" and a.ok for a in pipe.acks)
    _at_most_a_torn_first_and_last_line(link.decoder.stats)
    _check_map(pipe)


@pytest.mark.timeout(60)
@pytest.mark.slow
def test_virtual_robot_over_tcp_socket_url():
    with start_tcp("lecture_room", port=0, seed=3, speed="max") as robot:
        assert robot.url.startswith("socket://127.0.0.1:")
        pipe = _Pipeline(N_SCANS)
        link = SerialLink(robot.url, on_frames=pipe.on_frames)
        try:
            assert pipe.done.wait(30), f"only {len(pipe.scans)} scans arrived"
        finally:
            link.close()
    _check_map(pipe)


def _read_frames(port, n, timeout=10.0):
    dec = protocol.FrameDecoder()
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += dec.feed(port.read(4096))
    return got, dec


@pytest.mark.timeout(60)
def test_link_symlink_survives_a_reopen(tmp_path):
    link = tmp_path / "irmap-robot"
    with start_pty("lecture_room", speed=20.0, link=link) as robot:
        assert link_target(link) == robot.path
        for _ in range(2):  # open, close, open the same name again
            with serial.Serial(str(link), 115200, timeout=0.1) as port:
                port.write(protocol.cmd_identify())
                frames, dec = _read_frames(port, 30)
            assert len(frames) >= 30
            assert any(isinstance(f, protocol.OdometryFrame) for f in frames)
        assert robot.running
    assert not link.exists()  # removed on stop


@pytest.mark.timeout(60)
def test_simulate_pty_process_serves_frames_and_stops_on_sigterm(tmp_path):
    link = tmp_path / "robot"
    proc = subprocess.Popen(
        [sys.executable, "-m", "irmap_gui.cli", "simulate", "--pty", "--link", str(link), "--speed", "5",
         "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else path
        assert os.path.realpath(link) == os.path.realpath(path)
        # what a serial terminal (pyserial's miniterm) sees: frame lines
        with serial.Serial(path, 115200, timeout=0.1) as port:
            port.write(protocol.cmd_rate(200))
            frames, dec = _read_frames(port, 60)
        types = {type(f).__name__ for f in frames}
        assert {"OdometryFrame", "ScanFrame", "AckFrame"} <= types
        _at_most_a_torn_first_and_last_line(dec.stats)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()
    assert not link.exists()


def test_realtime_runner_drops_what_nobody_reads_and_keeps_running():
    with start_pty("lecture_room", speed=50.0) as robot:
        deadline = time.monotonic() + 20
        while robot.bytes_dropped == 0 and time.monotonic() < deadline and robot.running:
            threading.Event().wait(0.05)
        assert robot.bytes_dropped > 0  # a serial overrun, as on hardware
        t = robot.robot.t_s
        assert t > 1.0
    assert robot.error is None
    assert np.isfinite(t)


@pytest.mark.timeout(60)
def test_simulate_tcp_process_prints_a_socket_url():
    proc = subprocess.Popen([sys.executable, "-m", "irmap_gui.cli", "simulate", "--tcp", "0", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:"), url
        port = serial.serial_for_url(url, timeout=0.1)
        try:
            frames, dec = _read_frames(port, 20)
        finally:
            port.close()
        assert any(isinstance(f, protocol.OdometryFrame) for f in frames)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()


# -- --link never replaces what is not our own stale link -----------------------------

def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.mark.timeout(60)
def test_link_refuses_a_regular_file_a_folder_and_a_foreign_symlink(tmp_path):
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    (tmp_path / "folder").mkdir()
    os.symlink(str(precious), tmp_path / "elsewhere")
    for name, what in (("notes.txt", "is a file"), ("folder", "is a folder"),
                       ("elsewhere", "not to a pseudo-terminal")):
        with pytest.raises(FileExistsError, match=what):
            start_pty("lecture_room", link=tmp_path / name)
    assert precious.read_text() == "keep me" and (tmp_path / "folder").is_dir()
    assert os.readlink(tmp_path / "elsewhere") == str(precious)


@pytest.mark.timeout(60)
def test_simulate_keeps_an_existing_file_at_link(tmp_path):
    precious = tmp_path / "robot"
    precious.write_text("keep me")
    proc = subprocess.run([sys.executable, "-m", "irmap_gui.cli", "simulate", "--pty", "--link",
                           str(precious), "--duration", "0.5", "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "is a file, not a link of ours" in proc.stderr
    assert precious.read_text() == "keep me"


@pytest.mark.timeout(60)
def test_a_stale_link_of_ours_is_replaced_a_live_or_unknown_one_is_not(tmp_path):
    other_master, other_slave = os.openpty()  # another program's terminal, reusing the pty
    try:
        other = os.ttyname(other_slave)
        link = tmp_path / "robot"
        os.symlink(other, link)
        with pytest.raises(FileExistsError, match="no virtual robot of ours"):
            start_pty("lecture_room", link=link)  # no owner known: not ours to replace
        (tmp_path / "robot.owner").write_text(f"{_dead_pid()} {other}\n")
        with start_pty("lecture_room", speed=5.0, link=link) as robot:  # ours, and stale
            assert link_target(link) == robot.path
            with pytest.raises(FileExistsError, match="belongs to a running virtual robot"):
                # a second runner (another process, as the owner file says) is refused
                (tmp_path / "robot.owner").write_text(f"{os.getppid()} {robot.path}\n")
                start_pty("lecture_room", link=link)
            (tmp_path / "robot.owner").write_text(f"{os.getpid()} {robot.path}\n")
        assert not link.exists() and not (tmp_path / "robot.owner").exists()
        os.symlink("/dev/pts/999999", link)  # its pty is gone: stale whoever made it
        with start_pty("lecture_room", speed=5.0, link=link) as robot:
            assert link_target(link) == robot.path
    finally:
        os.close(other_master)
        os.close(other_slave)


@pytest.mark.timeout(60)
def test_a_stopped_virtual_robot_still_says_who_it_is():
    with start_pty("lecture_room", speed=20.0) as robot:
        link = SerialLink(robot.path)
        try:
            link.require_device()
            link.send_command("STOP")
            link.require_device()  # already heard; now listen again as a new host would
            link.identity = None
            link.reconnect()
            # (frames the robot wrote before the STOP reached it may still be in the
            # pty and be heard at once: only an $ID sets the identity again, so wait for it)
            link.require_device(5.0)
            from polling import wait_until

            assert wait_until(lambda: link.identity is not None, 10.0)  # its idle $ID, not streaming
        finally:
            link.close()
