"""The sensors bridge end to end: real ptys and pyserial loop://, real ZeroMQ,
MAVLink decoded by pymavlink, a port that vanishes and comes back."""

from __future__ import annotations

import os
import time
import tty
from pathlib import Path

import pytest
import serial
from pymavlink.dialects.v20 import ardupilotmega

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.link import codec
from dronesem.link.sensors import SensorsNode, port_url
from dronesem.link.text_format import format_line
from dronesem.messages import MavlinkBytes
from node_thread import Running

TOF = [1243, 1911, 0xFFFF, 8190, 29, 4000]  # front back right left up down


class Pty:
    """A pseudo-terminal with a symlink to its slave end, like the simulator's."""

    def __init__(self, link: Path):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.link = link
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.ttyname(self.slave))
        self.rx = codec.FrameParser()

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def read_frames(self) -> list[codec.Decoded]:
        out = []
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return out
            if not chunk:
                return out
            out += self.rx.feed(chunk)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link.is_symlink():
            self.link.unlink()


LOADED = 30.0  # an upper bound on a wait in s, for a machine under load; never a window


def wait_for(pred, timeout=5.0, every=None, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if every:
            every()
        got = pred()
        if got:
            return got
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def recv_while(sub: Subscriber, action, timeout=5.0, what="message"):
    """Repeat action until sub receives something (covers ZeroMQ's slow joiner)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        action()
        msg = sub.recv(50)
        if msg is not None:
            return msg
    raise AssertionError(f"no {what} within {timeout} s")


def sample_frame(seq: int) -> bytes:
    return codec.encode_sensor(seq, seq * 10, TOF, [-0.11, 0.07, 9.81], [0.01, -0.02, -0.09])


@pytest.fixture
def pty_link(tmp_path):
    p = Pty(tmp_path / "receiver")
    yield p
    p.close()


def node_on(bus_config, url: str, **kw) -> SensorsNode:
    bus_config["sensors"]["port"] = url
    bus_config["sensors"]["reopen_s"] = 0.2
    return SensorsNode(bus_config, **kw)


def test_bad_format_is_a_config_error(bus_config):
    from dronesem.config import ConfigError

    bus_config["sensors"]["format"] = "csv"
    with pytest.raises(ConfigError, match="sensors.format must be 'binary'"):
        SensorsNode(bus_config)


def test_port_url_sim_and_plain(bus_config, tmp_path):
    bus_config["sensors"]["port"] = "sim"
    bus_config["sim"]["serial_link"] = str(tmp_path / "sim-serial")
    assert port_url(bus_config) == str(tmp_path / "sim-serial")
    bus_config["sim"]["serial_link"] = "runs/nowhere-serial"
    assert port_url(bus_config).endswith(os.path.join("runs", "nowhere-serial"))
    assert os.path.isabs(port_url(bus_config))
    bus_config["sensors"]["port"] = "loop://"
    assert port_url(bus_config) == "loop://"


def test_sensors_over_pty(bus_config, pty_link):
    sub = Subscriber("sensors", bus_config)
    node = node_on(bus_config, str(pty_link.link))
    with Running(node):
        seq = iter(range(1, 10_000))
        first = recv_while(sub, lambda: pty_link.write(sample_frame(next(seq))), what="sensors sample")
        t_write = time.time()
        assert first.tof_mm.front == 1243 and first.tof_mm.back == 1911
        # 0xFFFF and 8190 become None; 29 (below the 30 mm minimum range) is too close: 0;
        # 4000 is the last valid value.
        assert first.tof_mm.right is None and first.tof_mm.left is None
        assert first.tof_far == ["left"]  # 8190: out of range (nothing within 4 m); 0xFFFF: no reading
        assert first.tof_mm.up == 0
        assert first.tof_mm.down == 4000
        assert first.accel_mps2 == [-0.11, 0.07, 9.81]  # float32 shown as the decimals sent
        assert first.gyro_rps == [0.01, -0.02, -0.09]
        assert first.sender_ms == first.sender_seq * 10
        assert first.src_stamp is not None and abs(first.src_stamp - t_write) < 2.0
        assert first.stamp >= first.src_stamp
        # A burst with garbage and a corrupted frame in it: the good samples all arrive.
        sub.drain()
        base = 20_000
        bad = bytearray(sample_frame(base + 1))
        bad[12] ^= 0xFF
        burst = b"\x00garbage\xa5" + sample_frame(base) + bytes(bad) + sample_frame(base + 2) + sample_frame(base + 3)
        pty_link.write(burst)
        got = []
        wait_for(lambda: (got.extend(m.sender_seq for m in sub.drain()) or base + 3 in got), what="burst")
        assert [s for s in got if s >= base] == [base, base + 2, base + 3]
        wait_for(lambda: node.errors.get("link_bad_crc", 0) >= 1, what="bad CRC counted")
        assert node.errors["link_garbage_bytes"] > 0
        assert node.errors.get("samples_lost", 0) >= 1  # seq base+1 never arrived
        assert node.info["port"]["open"] is True
        wait_for(lambda: node.info["port"]["sample_hz"] > 0, what="sample rate measured")
        assert node.info["port"]["expected_hz"] == 100.0
    sub.close()


def test_text_format_over_pty(bus_config, pty_link):
    bus_config["sensors"]["format"] = "text"
    sub = Subscriber("sensors", bus_config)
    node = node_on(bus_config, str(pty_link.link))
    s = codec.SensorSample(0, 0, (870, 655, 1911, 1243, 412, 8190), (-0.11, 0.07, 9.81), (0.01, -0.02, -0.09))
    line = (format_line(s) + "\r\n").encode()
    with Running(node):
        msg = recv_while(sub, lambda: pty_link.write(line), what="text sample")
        assert msg.tof_mm.front == 870 and msg.tof_mm.left == 1243 and msg.tof_mm.down is None
        assert msg.accel_mps2 == pytest.approx([-0.11, 0.07, 9.81])
        pty_link.write(b"this is not a sensor line\n")
        wait_for(lambda: node.errors.get("link_bad_line", 0) == 1, what="bad line counted")
    sub.close()


def test_sensors_over_loop_url_injected(bus_config):
    """A pyserial loop:// port: what the test writes, the node reads."""
    port = serial.serial_for_url("loop://", timeout=0)
    sub = Subscriber("sensors", bus_config)
    node = node_on(bus_config, "loop://", port=port)
    with Running(node):
        seq = iter(range(1, 10_000))
        msg = recv_while(sub, lambda: port.write(sample_frame(next(seq))), what="loop:// sample")
        assert msg.tof_mm.front == 1243 and msg.tof_mm.right is None
    sub.close()


def heartbeat_bytes(mav) -> bytes:
    return mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)


def test_mavlink_round_trip_over_loop_url(bus_config):
    """The node opens loop:// itself: bytes on mavlink_tx leave as type 0x02
    frames, come back through the loop, and are published on telemetry."""
    tx = Publisher("mavlink_tx", bus_config)
    tel = Subscriber("telemetry", bus_config)
    node = node_on(bus_config, "loop://")
    gcs = ardupilotmega.MAVLink(None, srcSystem=255, srcComponent=190)
    with Running(node):
        msg = recv_while(tel, lambda: tx.send(MavlinkBytes(data=heartbeat_bytes(gcs))), what="telemetry")
        assert msg.msg_type == "HEARTBEAT"
        assert msg.fields["type"] == 6 and msg.fields["autopilot"] == 8
        assert ardupilotmega.MAVLink(None).parse_buffer(msg.raw)[0].get_type() == "HEARTBEAT"
        # A message longer than one frame (300 bytes of several packets) survives the split.
        tel.drain()
        many = b"".join(
            gcs.statustext_encode(6, f"chunk {i} {'x' * 40}".encode()).pack(gcs) for i in range(6)
        )
        assert len(many) > codec.MAVLINK_CHUNK
        tx.send(MavlinkBytes(data=many))
        texts = []
        wait_for(lambda: (texts.extend(m.fields.get("text") for m in tel.drain()
                                        if m.msg_type == "STATUSTEXT") or len(texts) >= 6), what="statustexts")
        assert texts[:6] == [f"chunk {i} {'x' * 40}" for i in range(6)]
    tx.close()
    tel.close()


def test_mavlink_relay_both_ways_over_pty(bus_config, pty_link):
    tx = Publisher("mavlink_tx", bus_config)
    tel = Subscriber("telemetry", bus_config)
    node = node_on(bus_config, str(pty_link.link))
    gcs = ardupilotmega.MAVLink(None, srcSystem=255, srcComponent=190)
    fc = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
    with Running(node):
        # host -> link: frames on the pty carrying a HEARTBEAT that pymavlink decodes
        got: list[codec.Decoded] = []
        wait_for(lambda: got.extend(pty_link.read_frames()) or got,
                 every=lambda: tx.send(MavlinkBytes(data=heartbeat_bytes(gcs))), what="frames on the pty")
        assert got[0].ftype == codec.TYPE_MAVLINK
        decoded = ardupilotmega.MAVLink(None).parse_buffer(got[0].value)
        assert decoded[0].get_type() == "HEARTBEAT" and decoded[0].get_srcSystem() == 255
        # link -> host: an ATTITUDE from the flight controller, published on telemetry
        att = fc.attitude_encode(1234, 0.1, -0.2, 1.5, 0.0, 0.0, 0.01).pack(fc)
        msg = recv_while(tel, lambda: pty_link.write(codec.encode_mavlink(att)[0]), what="ATTITUDE")
        assert msg.msg_type == "ATTITUDE"
        assert msg.fields["yaw"] == pytest.approx(1.5) and msg.fields["time_boot_ms"] == 1234
        assert msg.raw == att and msg.src_stamp is not None
    tx.close()
    tel.close()


def test_link_status_and_outage_on_health(bus_config, tmp_path):
    """No port yet, then a port, then USB pulled (pty closed, link removed), then
    back on a new pty: the node never dies and health tells the story. Each step
    waits for the one before it to have happened (never for a fixed time); the
    timeouts are only bounds for a loaded machine."""
    link = tmp_path / "receiver"
    broker = Broker(bus_config)
    health = Subscriber("health", bus_config)
    sub = Subscriber("sensors", bus_config)
    node = node_on(bus_config, str(link))

    def sensors_health():
        """The newest heartbeat of the node since the last call, if any."""
        mine = [m for m in health.drain() if m.process == "sensors"]
        return mine[-1] if mine else None

    try:
        with Running(node, duration_s=4 * LOADED):
            h = wait_for(lambda: (lambda m: m if m and m.info["port"]["last_error"] != "not opened yet"
                                  else None)(sensors_health()), timeout=LOADED, what="a heartbeat while the port is missing")
            assert h.info["port"]["open"] is False and "does not exist" in h.info["port"]["last_error"]
            wait_for(lambda: node.errors.get("port_open_failed", 0) >= 2, timeout=LOADED, what="open retried")

            first = Pty(link)
            seq = iter(range(1, 100_000))
            recv_while(sub, lambda: first.write(sample_frame(next(seq))), timeout=LOADED, what="sample on the first pty")
            first.write(codec.encode_link_status(500, 3, -58))
            h = wait_for(lambda: (lambda m: m if m and m.info.get("link") else None)(sensors_health()),
                         timeout=LOADED, what="link status on health")
            assert h.info["link"]["espnow_ok"] == 500 and h.info["link"]["rssi_dbm"] == -58
            assert h.info["port"]["open"] is True

            first.write(sample_frame(next(seq))[:20])  # cut off mid-frame by the unplug
            # Unplug only once the node holds the cut frame (read, waiting for its rest):
            # the order the test asserts, whatever the machine's load.
            wait_for(lambda: node.parser.pending == 20, timeout=LOADED, what="the cut frame read")
            first.close()  # the receiver is unplugged: reads fail with EIO
            wait_for(lambda: not node.info["port"]["open"], timeout=LOADED, what="outage noticed")
            h = wait_for(lambda: (lambda m: m if m and not m.info["port"]["open"] else None)(sensors_health()),
                         timeout=LOADED, what="outage on health")
            assert h.errors["port_lost"] >= 1
            wait_for(lambda: node.info["port"]["down_s"] > 0.2, timeout=LOADED, what="outage duration")

            second = Pty(link)  # plugged back in (a new tty, the same path)
            try:
                sub.drain()
                msg = recv_while(sub, lambda: second.write(sample_frame(next(seq))), timeout=LOADED, what="sample after reopen")
                assert msg.tof_mm.front == 1243
                assert node.info["port"]["open"] is True and node.info["port"]["opens"] == 2
                assert node.errors.get("link_truncated", 0) >= 1
            finally:
                second.close()
    finally:
        health.close()
        sub.close()
        broker.close()


def test_repointed_link_is_followed(bus_config, tmp_path):
    """The simulator restarted: the symlink now names a new pty while the old one lives on."""
    link = tmp_path / "receiver"
    sub = Subscriber("sensors", bus_config)
    old = Pty(link)
    node = node_on(bus_config, str(link))
    new = None
    try:
        with Running(node):
            seq = iter(range(1, 100_000))
            recv_while(sub, lambda: old.write(sample_frame(next(seq))), what="sample on the old pty")
            old_master, old_slave = old.master, old.slave
            new = Pty(link)  # replaces the symlink
            msg = recv_while(sub, lambda: new.write(codec.encode_sensor(
                next(seq), 0, [555] * 6, [0, 0, 0], [0, 0, 0])), timeout=5, what="sample on the new pty")
            while msg.tof_mm.front != 555:
                msg = sub.recv(int(LOADED * 1000))  # old samples still queued; a loaded machine is slow to send the rest
                assert msg is not None
            assert node.info["port"]["opens"] == 2
            os.close(old_master)
            os.close(old_slave)
    finally:
        if new:
            new.close()
        sub.close()
