"""`dronesem record` / `dronesem replay`: every topic to a file with timestamps,
and back onto the bus with the original timing."""

import subprocess
import sys
import threading
import time

import pytest

from dronesem.bus import Publisher, SubMaster
from dronesem.messages import Command, Frame, Health, Sensors, Tof
from dronesem.recording import Player, Recorder, RecordingError, messages, read_log


def sensors(i):
    return Sensors(tof_mm=Tof(front=1000 + i, left=None), accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0],
                   sender_seq=i, src_stamp=time.time())


def test_record_then_replay_with_original_timing(bus_config, tmp_path):
    log = tmp_path / "flight.dslog"
    rec = Recorder(log, bus_config, ["sensors", "frames", "commands", "health"])
    th = threading.Thread(target=rec.run, kwargs={"duration_s": 2.5})
    th.start()
    time.sleep(0.4)
    ps = Publisher("sensors", bus_config)
    pf = Publisher("frames", bus_config)
    pc = Publisher("commands", bus_config)
    time.sleep(0.3)
    for i in range(20):
        ps.send(sensors(i))
        if i % 5 == 0:
            pf.send(Frame(frame_id=i, width=2, height=2, jpeg=b"\xff\xd8jpeg" + bytes([i])))
        time.sleep(0.05)  # 20 Hz for 1 s
    pc.send(Command(vx=0.1, vy=0, vz=0, yaw=0, source="rule", reason="end"))
    th.join()
    for p in (ps, pf, pc):
        p.close()
    assert rec.counts["sensors"] == 20 and rec.counts["frames"] == 4 and rec.counts["commands"] == 1

    recorded = list(messages(log))
    assert [m.sender_seq for _, n, m in recorded if n == "sensors"] == list(range(20))
    assert [m.frame_id for _, n, m in recorded if n == "frames"] == [0, 5, 10, 15]
    span = recorded[-1][0] - recorded[0][0]
    assert 0.9 < span < 1.6

    # Replay into a fresh subscriber; timing and content as recorded.
    player = Player(log, bus_config)
    sm = SubMaster(["sensors", "frames", "commands"], bus_config)
    got = []
    recv_t = []
    t_play = threading.Thread(target=player.run)
    t_play.start()
    t_end = time.monotonic() + 5
    while time.monotonic() < t_end and not any(m.source == "rule" for n, m in got if n == "commands"):
        if sm.update(50):
            for n in sm.subs:
                got.extend((n, m) for m in sm.msgs[n])
                if n == "sensors":
                    recv_t.extend(time.monotonic() for _ in sm.msgs[n])
    t_play.join()
    seqs = [m.sender_seq for n, m in got if n == "sensors"]
    assert seqs == list(range(20))
    assert 0.75 < recv_t[-1] - recv_t[0] < 1.5, "replay did not keep the recorded timing"
    # Restamped to now, so consumers do not take the data as stale.
    last = [m for n, m in got if n == "sensors"][-1]
    assert abs(time.time() - last.src_stamp) < 2.0
    assert [m.frame_id for n, m in got if n == "frames"][-1] == 15
    sm.close()


def test_a_file_that_is_not_a_log_is_refused(tmp_path):
    bad = tmp_path / "x.dslog"
    bad.write_bytes(b"\x00\x01garbage")
    with pytest.raises(RecordingError, match="not a dronesem log"):
        read_log(bad)
    empty = tmp_path / "e.dslog"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError):
        read_log(empty)


def test_a_truncated_log_keeps_what_was_read(bus_config, tmp_path):
    log = tmp_path / "t.dslog"
    rec = Recorder(log, bus_config, ["health"])
    import msgpack
    with open(log, "wb") as f:
        f.write(msgpack.packb({"format": "dronesem-log", "version": 1, "started": 0, "topics": ["health"]}))
        from dronesem.bus import encode
        from dronesem.topics import topic
        for i in range(3):
            f.write(msgpack.packb([float(i), "health", encode(topic("health"), Health(process="p", pid=i))]))
        f.write(b"\x93\xcb")  # cut mid-record
    rec.stop()
    assert [m.pid for _, _, m in messages(log)] == [0, 1, 2]


def test_cli_replay_reports_a_bad_file(tmp_path):
    bad = tmp_path / "bad.dslog"
    bad.write_text("nope")
    r = subprocess.run([sys.executable, "-m", "dronesem.cli", "replay", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "not a dronesem log" in r.stdout
