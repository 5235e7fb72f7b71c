"""The depth process end to end over real sockets, on the recorded frames,
with a tiny Depth Anything V2 built and saved here in the real format."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import tiny_models

from dronesem.bus import Broker, Publisher, Subscriber
from dronesem.config import load_config
from dronesem.messages import Frame, Sensors, SimFrame, Tof
from dronesem.perception import depth_metric, depth_node
from dronesem.perception.calibration import load_camera
from dronesem.blobs import depth_map
from dronesem.perception.depth_node import DepthAnything, DepthNode
from node_thread import Running

FRAMES = sorted((Path(__file__).parent / "data" / "frames").glob("*.jpg"))


@pytest.fixture(scope="session")
def depth_model(tmp_path_factory) -> Path:
    return tiny_models.depth_anything(tmp_path_factory.mktemp("models"))


def _with(config: dict, *sets: str) -> dict:
    return load_config(
        overrides=[
            f"bus.port_offset={config['bus']['port_offset']}",
            f"run.dir={config['run']['dir']}",
            *sets,
        ]
    )


def _frame(k: int, stamp: float | None = None, intrinsics=None) -> Frame:
    return Frame(
        frame_id=k,
        width=320,
        height=240,
        jpeg=FRAMES[k % len(FRAMES)].read_bytes(),
        src_stamp=time.time() if stamp is None else stamp,
        intrinsics=intrinsics,
    )


def _feed_until(pub_frames, sub_depth, make_frame, extra=None, timeout_s=20.0, want=1):
    """Publish frames until ``want`` depth messages came back (the node may still be loading)."""
    got = []
    k = 0
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        if extra:
            extra()
        pub_frames.send(make_frame(k))
        k += 1
        m = sub_depth.recv(300)
        if m is not None:
            got.append(m)
    return got


def test_model_wrapper_runs_real_inference(depth_model):
    m = DepthAnything(depth_model, input_size=266)
    a = cv2.imread(str(FRAMES[0]))
    raw = m(a)
    assert raw.shape == (240, 320) and raw.dtype == np.float32
    assert np.isfinite(raw).all() and raw.max() > raw.min()
    raw2 = m(cv2.flip(a, 1))
    assert not np.allclose(raw, raw2)
    # input_size drives the processor's resize (short side, multiple of 14).
    px = m.processor(
        images=cv2.cvtColor(a, cv2.COLOR_BGR2RGB),
        return_tensors="pt",
        size={"height": 266, "width": 266},
    )
    assert px["pixel_values"].shape[-2] == 266 and px["pixel_values"].shape[-1] % 14 == 0


def test_depth_process_fits_metres_to_the_front_tof(bus_config, depth_model):
    # The fit over a window (its pairs are counted below), not the one-frame default.
    cfg = _with(bus_config, "mode=hardware", f"depth.model={depth_model}", "depth.rate_hz=20.0",
                "depth.tof_window=12")
    frames, sensors = Publisher("frames", cfg), Publisher("sensors", cfg)
    sub = Subscriber("depth", cfg)

    def tof():
        sensors.send(Sensors(tof_mm=Tof(front=1500), accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0]))

    with Running(DepthNode(cfg)) as node:
        got = _feed_until(frames, sub, lambda k: _frame(k, stamp=1000.0 + k), extra=tof, want=2)
    for s in (frames, sensors, sub):
        s.close()
    assert len(got) >= 2
    m = got[-1]
    assert m.kind == "metric" and m.conversion == "tof-fit" and not m.standin
    assert (m.width, m.height, m.dtype, m.scale) == (320, 240, "float16", 1.0)
    assert m.src_stamp == 1000.0 + m.frame_id, "src_stamp is the frame's capture time"
    metres = depth_map(m)
    assert metres.shape == (240, 320) and np.isfinite(metres).all()
    # The fit makes the map's near end in the beam equal the ToF's depth along the
    # camera axis (1.5 m from a sensor 0.12 m behind and 0.04 m below the camera,
    # which is tilted down 10 degrees).
    box = depth_metric.tof_beam_box(load_camera(cfg, 320, 240).K, 320, 240, 27.0, 10.0, 4.0)
    beam = depth_metric.beam_disparity(-metres, box, 90.0)  # nearest = largest of -metres
    assert -beam == pytest.approx(depth_metric.tof_camera_z(1.5, 0.12, 0.04, 10.0), rel=0.03)
    assert node.info["model"] == {
        "role": "depth",
        "path": str(depth_model),
        "standin": False,
        "device": "cpu",
        "threads": 1,
        "head": "relative",
    }
    assert node.info["depth"]["conversion"] == "tof-fit"
    assert node.info["depth"]["fit"]["pairs"] >= 2
    assert "tof_fallback" not in node.errors


def test_node_conversion_is_right_away_from_the_beam(bus_config):
    """The node's own conversion path (to_metres: min-max for display, the fit on the
    raw disparity) on a 0.5-4 m scene with the beam on 2 m, then nearer and farther:
    1 m and 3 m come out right."""
    cfg = _with(bus_config, "mode=hardware", "depth.tof_percentile=50.0", "camera.pitch_deg=0.0",
                "depth.tof_offset_fwd_m=0.0", "depth.tof_offset_up_m=0.0", "depth.tof_window=12")
    node = DepthNode(cfg)
    K = [300.0, 300.0, 160.0, 120.0]
    cols = np.linspace(0.5, 4.0, 320, dtype=np.float32)
    md = None
    try:
        for k, beam_m in enumerate([2.0, 1.5, 2.5, 1.2, 3.0, 2.0]):
            z = np.tile(cols, (240, 1))
            x1, y1, x2, y2 = (int(round(v)) for v in node.beam_box(_frame(k, intrinsics=K), 320, 240))
            z[y1:y2, x1:x2] = beam_m
            raw = 2.5 / z + 0.7  # disparity up to an unknown scale and shift
            node.tof_history.append((1000.0 + k, int(beam_m * 1000)))
            md = node.to_metres(raw, _frame(k, stamp=1000.0 + k, intrinsics=K))
            assert md.conversion == "tof-fit"
    finally:
        node._health.close()
    for target in (1.0, 3.0):
        col = int(np.argmin(abs(cols - target)))
        assert md.metres[0, col] == pytest.approx(cols[col], rel=0.01)
    assert node.last_range is not None  # min-max of the raw map, kept for display


def test_without_tof_the_affine_map_is_used_and_counted(bus_config, depth_model):
    cfg = _with(
        bus_config,
        "mode=hardware",
        f"depth.model={depth_model}",
        "depth.rate_hz=20.0",
        "depth.affine_scale=2.0",
        "depth.affine_offset=0.5",
        "depth.dtype=float32",
    )
    frames, sub = Publisher("frames", cfg), Subscriber("depth", cfg)
    with Running(DepthNode(cfg)) as node:
        got = _feed_until(frames, sub, _frame)
    frames.close()
    sub.close()
    assert got, "a depth message"
    m = got[-1]
    assert m.conversion == "affine" and m.kind == "metric" and m.dtype == "float32"
    metres = depth_map(m)
    # metres = 2 (1 - n) + 0.5 with n min-max normalised: exactly [0.5, 2.5].
    assert metres.min() == pytest.approx(0.5, abs=1e-5) and metres.max() == pytest.approx(
        2.5, abs=1e-5
    )
    assert node.errors.get("tof_fallback", 0) >= 1


def test_configured_affine_needs_no_tof(bus_config, depth_model):
    cfg = _with(
        bus_config, "mode=hardware", f"depth.model={depth_model}", "depth.conversion=affine"
    )
    frames, sub = Publisher("frames", cfg), Subscriber("depth", cfg)
    with Running(DepthNode(cfg)) as node:
        got = _feed_until(frames, sub, _frame)
    frames.close()
    sub.close()
    assert got and got[-1].conversion == "affine"
    assert "tof_fallback" not in node.errors


def test_standin_in_sim_is_the_ground_truth_of_the_same_frame(bus_config, tmp_path):
    cfg = _with(bus_config, "mode=sim", f"depth.model={tmp_path / 'absent'}", "depth.rate_hz=20.0")
    frames, sim, sub = (
        Publisher("frames", cfg),
        Publisher("sim_camera", cfg),
        Subscriber("depth", cfg),
    )
    h, w = 120, 160  # the simulator renders at half the frame size
    truth = {}

    def make(k):
        fid = 500 + k
        gt = (np.linspace(0.5, 4.0, w, dtype=np.float32)[None, :] + np.float32(k) * 0.01).repeat(
            h, 0
        )
        truth[fid] = gt
        sim.send(
            SimFrame(
                frame_id=fid,
                width=w,
                height=h,
                intrinsics=[100.0, 100.0, 80.0, 60.0],
                rgb=np.zeros((h, w, 3), np.uint8).tobytes(),
                depth=gt.tobytes(),
                seg=np.full((h, w), -1, np.int32).tobytes(),
            )
        )
        time.sleep(0.02)  # the render reaches the depth process before the camera frame
        return _frame(fid, intrinsics=[200.0, 200.0, 160.0, 120.0])

    with Running(DepthNode(cfg)) as node:
        got = _feed_until(frames, sub, make, want=2)
    for s in (frames, sim, sub):
        s.close()
    assert got
    m = got[-1]
    assert m.standin and m.conversion == "ground-truth" and m.kind == "metric"
    assert (m.width, m.height) == (320, 240)
    expect = cv2.resize(truth[m.frame_id], (320, 240), interpolation=cv2.INTER_NEAREST)
    np.testing.assert_allclose(depth_map(m), expect, rtol=1e-3)
    assert node.info["model"]["standin"] is True
    assert "weights not found" in node.info["model"]["why"]


def test_missing_model_outside_sim_is_one_line_and_on_health(bus_config, tmp_path, caplog):
    missing = tmp_path / "no-depth-here"
    cfg = _with(bus_config, "mode=hardware", f"depth.model={missing}")
    broker = Broker(cfg)
    health = Subscriber("health", cfg)
    try:
        time.sleep(0.2)  # the health subscription reaches the broker
        with caplog.at_level(logging.ERROR, logger="dronesem.depth"):
            rc = depth_node.main(cfg)
        assert rc == 2
        errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
        assert len(errors) == 1 and "\n" not in errors[0]
        assert str(missing) in errors[0] and "scripts/fetch_models.py" in errors[0]
        reported = None
        deadline = time.monotonic() + 3
        while reported is None and time.monotonic() < deadline:
            h = health.recv(300)
            if h is not None and h.process == "depth" and "error" in h.info.get("model", {}):
                reported = h
        assert reported is not None
        assert str(missing) in reported.info["model"]["error"]
    finally:
        health.close()
        broker.close()


def test_a_broken_model_folder_is_one_line(bus_config, tmp_path, caplog):
    bad = tmp_path / "broken"
    bad.mkdir()
    (bad / "config.json").write_text('{"model_type": "depth_anything", "backbone_config": 7}')
    (bad / "model.safetensors").write_bytes(b"not safetensors")
    cfg = _with(bus_config, "mode=hardware", f"depth.model={bad}")
    with caplog.at_level(logging.ERROR, logger="dronesem.depth"):
        assert depth_node.main(cfg) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "\n" not in errors[0]
    assert str(bad) in errors[0] and "cannot be loaded" in errors[0]


def test_bad_settings_fail_at_start(bus_config, depth_model):
    with pytest.raises(ValueError, match="depth.dtype"):
        DepthNode(_with(bus_config, "depth.dtype=int8"))
    with pytest.raises(ValueError, match="depth.conversion"):
        DepthNode(_with(bus_config, "depth.conversion=magic"))
    with pytest.raises(ValueError, match="depth.threads"):
        DepthNode(_with(bus_config, "depth.threads=-1"))


@pytest.fixture(scope="session")
def metric_depth_model(tmp_path_factory) -> Path:
    return tiny_models.depth_anything(tmp_path_factory.mktemp("models"), head="metric")


def test_a_metric_model_gives_metres_itself(bus_config, metric_depth_model):
    """depth.conversion: auto (the default) with a metric head is ``tof-local``; with no
    ToF reading (no sensors here) its output is published as it is, in metres, no
    fallback is counted, and the wrapper says which head it loaded."""
    cfg = _with(bus_config, "mode=hardware", f"depth.model={metric_depth_model}", "depth.rate_hz=20.0",
                "depth.dtype=float32")
    frames, sub = Publisher("frames", cfg), Subscriber("depth", cfg)
    with Running(DepthNode(cfg)) as node:
        got = _feed_until(frames, sub, _frame)
    frames.close()
    sub.close()
    assert got and got[-1].conversion == "model" and got[-1].kind == "metric"
    metres = depth_map(got[-1])
    raw = DepthAnything(metric_depth_model, input_size=int(cfg["depth"]["input_size"]))(
        cv2.imread(str(FRAMES[got[-1].frame_id % len(FRAMES)])))
    assert np.allclose(metres, np.clip(raw, 0.05, 20.0), rtol=1e-4, atol=1e-4)
    assert 0.0 < metres.min() and metres.max() <= 20.0
    assert node.info["model"]["head"] == "metric"
    assert "tof_fallback" not in node.errors


def test_a_metric_model_is_rescaled_by_the_tof_near_the_beam(bus_config, metric_depth_model):
    """tof-local (the default for a metric head): with a front ToF reading the map's
    near end in the beam comes out at the ToF's depth, surfaces far from it in depth
    keep the network's metres, and health says the ratio."""
    cfg = _with(bus_config, "mode=hardware", f"depth.model={metric_depth_model}", "depth.rate_hz=20.0")
    node = DepthNode(cfg)
    try:
        node.model = DepthAnything(metric_depth_model, input_size=266)
        node.conv.set_metric(node.model.metric)
        assert node.conv.conversion == "tof-local"
        K = [300.0, 300.0, 160.0, 120.0]
        # A map of metres as the network gives them (the tiny random one saturates at 0 and 20 m).
        raw = np.tile(np.linspace(0.5, 6.0, 320, dtype=np.float32), (240, 1))
        box = node.beam_box(_frame(1, intrinsics=K), 320, 240)
        beam_net = -depth_metric.beam_disparity(-raw, box, 90.0)
        tof_m = 0.12 + 0.8 * beam_net  # the ToF says the beam's surface is nearer than the map
        node.tof_history.append((1001.0, int(round(tof_m * 1000))))
        md = node.to_metres(raw, _frame(1, stamp=1001.0, intrinsics=K))
        assert md.conversion == "tof-local" and md.scale == pytest.approx(
            depth_metric.tof_camera_z(tof_m, 0.12, 0.04, 10.0) / beam_net, rel=0.01)
        near = -depth_metric.beam_disparity(-md.metres, box, 90.0)
        assert near == pytest.approx(depth_metric.tof_camera_z(tof_m, 0.12, 0.04, 10.0), rel=0.02)
        far = raw > beam_net * 2.5
        assert far.any() and md.metres[far] == pytest.approx(raw[far], rel=1e-4)
        assert "tof_fallback" not in node.errors
    finally:
        node._health.close()


def test_a_metric_model_with_the_tof_fit_is_rescaled_to_the_tof(bus_config, metric_depth_model):
    """tof-fit on a metric model: its metres enter the fit as 1 / metres, so the map's
    near end in the beam comes out at the ToF's depth."""
    cfg = _with(bus_config, "mode=hardware", f"depth.model={metric_depth_model}", "depth.rate_hz=20.0",
                "depth.conversion=tof-fit")
    node = DepthNode(cfg)
    try:
        node.model = DepthAnything(metric_depth_model, input_size=266)
        node.conv.set_metric(node.model.metric)
        K = [300.0, 300.0, 160.0, 120.0]
        raw = node.model(cv2.imread(str(FRAMES[0])))
        node.tof_history.append((1001.0, 1800))
        md = node.to_metres(raw, _frame(1, stamp=1001.0, intrinsics=K))
        assert md.conversion == "tof-fit"
        box = node.beam_box(_frame(1, intrinsics=K), 320, 240)
        near = -depth_metric.beam_disparity(-md.metres, box, 90.0)
        assert near == pytest.approx(depth_metric.tof_camera_z(1.8, 0.12, 0.04, 10.0), rel=0.02)
    finally:
        node._health.close()


def test_conversion_model_with_a_relative_model_is_refused_in_one_line(bus_config, depth_model, caplog):
    cfg = _with(bus_config, "mode=hardware", f"depth.model={depth_model}", "depth.conversion=model")
    with caplog.at_level(logging.ERROR, logger="dronesem.depth"):
        assert depth_node.main(cfg) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "\n" not in errors[0]
    assert "metric" in errors[0] and "tof-fit" in errors[0] and str(depth_model) in errors[0]
