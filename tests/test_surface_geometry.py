"""Depth by geometry (perception/surface_geometry.py) on a scene whose true depth is
known in closed form, the surface network's file format and its errors, and the
depth process with the geometry on, over real sockets."""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from dronesem import models
from dronesem.blobs import depth_map
from dronesem.bus import Publisher, Subscriber
from dronesem.config import load_config
from dronesem.messages import Frame, Sensors, Tof
from dronesem.perception import surface_geometry as G
from dronesem.perception import surface_net
from dronesem.perception.depth_node import DepthNode
from dronesem.perception.ground import FloorView
from dronesem.sim.dataset import SURFACES
from node_thread import Running

import tiny_models

FRAMES = sorted((Path(__file__).parent / "data" / "frames").glob("*.jpg"))
H, W, FX, FY, CX, CY = 240, 320, 207.8461, 207.8461, 160.0, 120.0
CAM_H, PITCH = 0.9, math.radians(10.0)


def _room(wall_fwd_m: float = 2.5, panel=None, wall_yaw_deg: float = 0.0):
    """A camera CAM_H over the floor, tilted down PITCH, facing a wall ``wall_fwd_m``
    ahead (a plane perpendicular to the heading, or turned ``wall_yaw_deg`` about the
    vertical through that point): the true depth of every pixel and its surface
    label. ``panel`` (forward m, half width m, height m): an upright object's face
    standing on the floor, centred ahead."""
    v = (np.arange(H)[:, None] - CY) / FY
    xn = np.broadcast_to((np.arange(W)[None, :] - CX) / FX, (H, W))
    down = np.broadcast_to(v * math.cos(PITCH) + math.sin(PITCH), (H, W))
    fwd = np.broadcast_to(math.cos(PITCH) - v * math.sin(PITCH), (H, W))
    z_floor = np.where(down > 1e-6, CAM_H / np.maximum(down, 1e-6), np.inf)
    yaw = math.radians(wall_yaw_deg)  # the wall's normal on the floor plan: (sin, cos) of the yaw
    with np.errstate(divide="ignore"):
        z_wall = wall_fwd_m * math.cos(yaw) / (xn * math.sin(yaw) + fwd * math.cos(yaw))
    z_wall = np.where(z_wall > 0, z_wall, np.inf)
    floor = z_floor < z_wall
    depth = np.where(floor, z_floor, z_wall).astype(np.float32)
    surf = np.where(floor, G.FLOOR, G.WALL).astype(np.uint8)
    if panel is not None:
        f0, half, tall = panel
        z = f0 / fwd  # where each ray meets the panel's plane
        below_cam = z * down
        on = (np.abs(xn * z) <= half) & (below_cam <= CAM_H) & (below_cam >= CAM_H - tall) & (z < depth)
        surf[on] = G.OBJECT
        depth[on] = z[on]
    return depth, surf


def test_floor_and_walls_come_out_at_their_true_depth():
    """From a map wrong everywhere (1.7 m), floor pixels land on the floor plane and
    wall pixels at the wall, to 1 %, across the whole image, its corners included
    (the world's vertical lines converge under a tilted camera)."""
    true, surf = _room()
    wrong = np.full_like(true, 1.7)
    out, shares = G.floor_and_walls(wrong, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    fl, wl = surf == G.FLOOR, surf == G.WALL
    assert fl.any() and wl.any()
    assert np.allclose(out[fl], true[fl], rtol=1e-3)
    placed = wl & (out != 1.7)
    assert placed.mean() > 0.97 * wl.mean(), "nearly every wall pixel stands on a visible contact"
    assert np.allclose(out[placed], true[placed], rtol=0.01)
    assert shares["floor"] == pytest.approx(fl.mean()) and shares["wall"] == pytest.approx(placed.mean())


def test_furniture_stands_at_its_contact_and_the_wall_behind_on_its_line():
    """An upright face standing on the floor is put at its contact's range. The wall
    straight above it has no contact of its own in view: it is put on the line the
    wall draws beside the furniture (``extend``), or keeps the map's depth without."""
    true, surf = _room(panel=(1.3, 0.3, 0.5))
    obj = surf == G.OBJECT
    assert obj.sum() > 500
    wrong = np.full_like(true, 1.7)
    out, shares = G.floor_and_walls(wrong, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH), extend=False)
    right = obj & (np.abs(out - true) <= 0.01 * true)
    assert right.sum() > 0.98 * obj.sum(), "all but the edge pixels (1 px of the grid's resampling)"
    put = obj & (out != 1.7)
    top = np.where(obj[:, 160])[0].min()  # the panel's top edge in the centre column
    above = (slice(top - 20, top - 2), slice(150, 170))
    assert (surf[above] == G.WALL).all() and np.all(out[above] == 1.7)
    beside = (surf == G.WALL) & (np.arange(W)[None, :] < 60)
    placed = beside & (out != 1.7)
    assert placed.sum() > 0.95 * beside.sum() and np.allclose(out[placed], true[placed], rtol=0.01)
    assert shares["object"] == pytest.approx(put.mean()) and shares["extended"] == 0.0

    out, shares = G.floor_and_walls(wrong, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    assert np.allclose(out[above], true[above], rtol=0.01), "the wall's line runs on behind the furniture"
    wall = surf == G.WALL
    assert (np.abs(out - true) <= 0.01 * true)[wall].mean() > 0.98 and shares["extended"] > 0
    assert np.allclose(out[obj & right], true[obj & right], rtol=0.01), "the furniture is not touched"


def test_a_slanted_wall_into_the_bottom_edge_is_put_on_its_line():
    """A wall turned 55 degrees: its near end runs out of the image's bottom edge (no
    contact in view there), its far end stands on the floor. The near part is put on
    the line its far part draws, though the map reads it all 40 % too far."""
    true, surf = _room(wall_fwd_m=1.2, wall_yaw_deg=55.0)
    wall = (surf == G.WALL) & (true <= 4.0)  # the range the depth is judged on (far off, it runs to the horizon)
    at_bottom = wall[H - 1]
    assert 20 < at_bottom.sum() < W - 20, "the wall meets the bottom edge on one side only"
    wrong = (true * 1.4).astype(np.float32)
    off, _ = G.floor_and_walls(wrong, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH), extend=False)
    on, shares = G.floor_and_walls(wrong, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    near = np.zeros_like(wall)
    near[:, at_bottom] = True
    near &= wall
    with np.errstate(invalid="ignore"):  # rays above the horizon that never meet the wall: inf - inf
        assert np.median(np.abs(off - true)[near] / true[near]) > 0.1, "without the line: only bounded"
        good = np.abs(on - true) <= 0.02 * true
    assert good[near].mean() > 0.95 and good[wall].mean() > 0.97 and shares["extended"] > 0.05


def test_a_line_far_from_what_the_network_reads_is_refused():
    """Behind furniture there may be a corner or a door: a wall's line that puts the
    hidden wall at more than 1.5 times (or under half) the network's depth is not used."""
    true, surf = _room(panel=(1.3, 0.3, 0.5))
    near_map = np.full_like(true, 1.5)  # the wall behind is 2.5 m and more: the line says 1.7x
    out, _ = G.floor_and_walls(near_map, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    top = np.where(surf[:, 160] == G.OBJECT)[0].min()
    assert np.all(out[top - 20:top - 2, 150:170] == 1.5)


def test_a_wall_at_the_bottom_edge_is_not_put_far_beyond_the_network():
    """Right in front of the camera the network is rescaled to the front ToF and the
    shield reads its range: a wall's line that says the wall running out of the
    bottom edge is over 1.2 times farther than the network reads it is not used
    there, while the same wall standing on its contact higher up still is."""
    true, surf = _room(wall_fwd_m=1.2, wall_yaw_deg=55.0)
    wall = (surf == G.WALL) & (true <= 4.0)
    at_bottom = wall[H - 1]
    near_map = (true * 0.7).astype(np.float32)  # the line says 1.43x the network
    on, _ = G.floor_and_walls(near_map, surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    near = np.zeros_like(wall)
    near[H - 60:, at_bottom] = True  # the bottom rows of the columns the wall runs out of
    near &= wall
    assert near.sum() > 1000
    pushed = on[near] > 1.2 * near_map[near] + 1e-6
    assert pushed.mean() < 0.01, "never pushed far out at the bottom edge (but where it meets the floor)"
    assert np.median(on[near] / true[near]) < 0.8
    standing = wall & ~at_bottom[None, :]  # columns where the wall stands on the floor in view
    with np.errstate(invalid="ignore"):  # rays above the horizon that never meet the wall: inf - inf
        good = np.abs(on - true) <= 0.02 * true
    assert good[standing].mean() > 0.9, "the contacts in view still place the wall"


def test_a_wall_into_the_bottom_edge_is_cut_to_the_floor_there_never_pushed_out():
    """A wall 0.5 m ahead fills the image: no floor in view, no contact. It must be
    nearer than the floor at the bottom edge would be, so a map that reads it 3 m
    off is cut to that bound, and a map that reads it nearer is left alone."""
    true, surf = _room(wall_fwd_m=0.5)
    assert (surf == G.WALL).all()
    far, shares = G.floor_and_walls(np.full_like(true, 3.0), surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    bottom = CAM_H / ((H - 1 - CY) / FY * math.cos(PITCH) + math.sin(PITCH))  # the floor's depth there
    assert shares["bounded"] > 0.97 and np.all(far <= 3.0) and far[H - 1, 160] == pytest.approx(bottom, rel=0.02)
    assert np.all(far >= true * 0.999), "the bound never puts a wall nearer than it is"
    near, _ = G.floor_and_walls(np.full_like(true, 0.3), surf, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    assert np.all(near == 0.3)
    # a piece of furniture right in front of the camera is bounded the same way
    box = np.full_like(surf, G.OBJECT)
    far_box, shares = G.floor_and_walls(np.full_like(true, 3.0), box, FX, FY, CX, CY, FloorView(CAM_H, PITCH))
    assert shares["bounded"] > 0.97 and far_box[H - 1, 160] == pytest.approx(bottom, rel=0.02)


def test_floor_only_and_off_and_unknown_height():
    true, surf = _room()
    wrong = np.full_like(true, 1.7)
    K = [[FX, 0, CX], [0, FY, CY], [0, 0, 1]]
    out, shares = G.apply(wrong, surf, K, W, H, CAM_H, 10.0, "floor")
    assert shares["wall"] == 0.0 and np.all(out[surf == G.WALL] == 1.7)
    assert np.allclose(out[surf == G.FLOOR], true[surf == G.FLOOR], rtol=1e-3)
    for mode, height in (("none", CAM_H), ("upright", None)):  # off, or no down ToF yet
        same, none = G.apply(wrong, surf, K, W, H, height, 10.0, mode)
        assert same is wrong and none is None
    # a map at half the image's size: K is scaled to it
    small = cv2.resize(surf, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)
    half, _ = G.apply(np.full((H // 2, W // 2), 1.7, np.float32), small, K, W, H, CAM_H, 10.0, "upright")
    ref = cv2.resize(true, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)
    ok = small == G.FLOOR
    assert np.allclose(half[ok], ref[ok], rtol=0.03)


def test_geometry_modes_resolve_and_wrong_ones_are_refused():
    assert G.mode_for("auto", sim=True) == "upright" and G.mode_for("auto", sim=False) == "none"
    assert G.mode_for("floor", sim=False) == "floor"
    with pytest.raises(ValueError, match="depth.geometry 'magic': use one of auto, none, floor, upright"):
        G.mode_for("magic", sim=True)
    with pytest.raises(ValueError, match="does not match"):
        G.floor_and_walls(np.ones((4, 4)), np.ones((5, 4), np.uint8), FX, FY, CX, CY, FloorView(1, 0.1))


def test_a_speck_of_a_wrong_label_no_longer_cuts_a_wall_off_its_contact():
    """The U-Net's labels are cleaned by their most common value around each pixel: a
    few pixels of "object" across a wall, just above its contact, would leave the
    wall above them with no floor under it (left to the network's wrong depth)."""
    true, surf = _room()
    wrong = np.full_like(true, 1.7)
    specked = surf.copy()
    contact = np.argmax(surf[::-1] == G.WALL, axis=0)  # rows up from the bottom to the wall, per column
    rows = H - 1 - contact
    for c in range(100, 220, 4):  # a dotted band of 2 x 2 specks on the wall, 3 px above the floor
        specked[rows[c] - 4:rows[c] - 2, c:c + 2] = G.OBJECT
    cut, _ = G.floor_and_walls(wrong, specked, FX, FY, CX, CY, FloorView(CAM_H, PITCH), extend=False)
    clean = surface_net.mode_filter(specked)
    assert np.array_equal(clean, surf) or (clean != surf).mean() < 0.002
    fixed, _ = G.floor_and_walls(wrong, clean, FX, FY, CX, CY, FloorView(CAM_H, PITCH), extend=False)
    wall = (surf == G.WALL) & (np.arange(W)[None, :] >= 100) & (np.arange(W)[None, :] < 220)
    assert (cut[wall] == 1.7).mean() > 0.3, "the specks cut the wall above them off its contact"
    assert np.allclose(fixed[wall], true[wall], rtol=0.01)


# --- the surface network's file -------------------------------------------------------------
def test_a_saved_surface_network_loads_and_labels_every_pixel(tmp_path):
    path = tiny_models.surface_net(tmp_path)
    net = surface_net.SurfaceNet(path)
    img = cv2.imread(str(FRAMES[0]))
    p = net.probabilities(img)
    assert p.shape == (len(SURFACES), surface_net.DEFAULT_SIZE[1], surface_net.DEFAULT_SIZE[0])
    assert np.allclose(p.sum(0), 1.0, atol=1e-4)
    labels = net(img, (240, 320))
    assert labels.shape == (240, 320) and labels.dtype == np.uint8 and labels.max() < len(SURFACES)
    assert set(np.unique(labels)) <= {G.FLOOR, G.WALL}  # the tiny net says floor or wall
    unsure = net(img, (240, 320), min_prob=0.999)  # ... and is never that sure: "none", left alone
    assert (unsure == 0).mean() > 0.9


def test_a_bad_surface_network_file_is_one_line(tmp_path):
    with pytest.raises(surface_net.SurfaceLoadError, match="no surface network file.*train_surface.py"):
        surface_net.SurfaceNet(tmp_path / "absent.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(surface_net.SurfaceLoadError, match="not a surface network file"):
        surface_net.SurfaceNet(junk)
    import torch

    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, str(other))
    with pytest.raises(surface_net.SurfaceLoadError, match="not a dronesem-surface-unet-1 file"):
        surface_net.SurfaceNet(other)
    bent = tmp_path / "bent.pt"
    ck = torch.load(str(tiny_models.surface_net(tmp_path)), weights_only=True)
    ck["widths"] = [4, 8, 16]
    torch.save(ck, str(bent))
    with pytest.raises(surface_net.SurfaceLoadError, match="weights do not fit"):
        surface_net.SurfaceNet(bent)


def test_dronesem_models_says_when_the_surface_network_is_used(tmp_path):
    path = tiny_models.surface_net(tmp_path)
    sim = load_config(overrides=["mode=sim", f"depth.surface_model={path}"])
    assert models.status(sim, "depth_surface").in_use == "model"
    off = load_config(overrides=["mode=sim", f"depth.surface_model={path}", "depth.geometry=none"])
    st = models.status(off, "depth_surface")
    assert st.in_use == "standin" and st.note == "depth.geometry none"
    hw = load_config(overrides=["mode=hardware", f"depth.surface_model={path}"])
    assert models.status(hw, "depth_surface").in_use == "standin"  # auto: off outside the simulator
    gt = load_config(overrides=["mode=sim", f"depth.surface_model={path}", "depth.ground_truth=true"])
    assert "ground_truth" in models.status(gt, "depth_surface").note


# --- the depth process -------------------------------------------------------------------------
def _with(config: dict, *sets: str) -> dict:
    return load_config(overrides=[f"bus.port_offset={config['bus']['port_offset']}",
                                  f"run.dir={config['run']['dir']}", *sets])


def test_depth_process_puts_floor_and_walls_by_geometry(bus_config, tmp_path):
    """With depth.geometry walls, a surface network and the down ToF, the published
    map is the network's map with the surface network's floor and walls put by
    geometry (the same function eval perception uses), and health says how much."""
    net_path = tiny_models.surface_net(tmp_path)
    cfg = _with(bus_config, "mode=hardware", f"depth.model={tiny_models.depth_anything(tmp_path, head='metric')}",
                "depth.rate_hz=20.0", "depth.dtype=float32", "depth.geometry=upright",
                f"depth.surface_model={net_path}", "depth.surface_min_prob=0.0", "depth.conversion=model",
                "depth.floor_clamp=false")
    frames, sensors, sub = Publisher("frames", cfg), Publisher("sensors", cfg), Subscriber("depth", cfg)
    got = []
    with Running(DepthNode(cfg)) as node:
        deadline = time.monotonic() + 30
        k = 0
        while time.monotonic() < deadline and not (got and node.info.get("depth", {}).get("geometry")):
            sensors.send(Sensors(tof_mm=Tof(down=800), accel_mps2=[0, 0, 9.8], gyro_rps=[0, 0, 0]))
            time.sleep(0.02)
            frames.send(Frame(frame_id=k, width=320, height=240, jpeg=FRAMES[0].read_bytes(),
                              src_stamp=time.time()))
            k += 1
            m = sub.recv(300)
            if m is not None:
                got.append(m)
        info = dict(node.info)
        model = node.model
        cam = node.camera_for(Frame(frame_id=0, width=320, height=240, jpeg=b""))
        height = node.floor.height_m(None)
    for s in (frames, sensors, sub):
        s.close()
    assert got and info["geometry"] == {"mode": "upright", "surface_model": str(net_path)}
    geo = info["depth"]["geometry"]
    assert geo is not None and geo["floor"] + geo["wall"] > 0
    img = cv2.imread(str(FRAMES[0]))
    raw = np.clip(model(img), 0.05, 20.0)
    labels = surface_net.SurfaceNet(net_path)(img, raw.shape, 0.0)
    want, _ = G.apply(raw, labels, cam.K, 320, 240, height, 10.0, "upright")
    assert np.allclose(depth_map(got[-1]), want, rtol=1e-4, atol=1e-4)


def test_without_a_surface_network_the_depth_process_runs_without_geometry(bus_config, tmp_path, caplog):
    cfg = _with(bus_config, "mode=hardware", f"depth.model={tiny_models.depth_anything(tmp_path, head='metric')}",
                "depth.geometry=upright", f"depth.surface_model={tmp_path / 'absent.pt'}")
    node = DepthNode(cfg)
    try:
        with caplog.at_level(logging.WARNING):
            node.setup()
        assert node.surface is None and node.geometry == "none"
        assert "no surface network" in node.info["geometry"]["why"]
        assert any("depth.geometry upright but no surface network" in r.getMessage() for r in caplog.records)
    finally:
        node._health.close()


def test_a_broken_surface_network_stops_the_depth_process_in_one_line(bus_config, tmp_path):
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x00" * 64)
    cfg = _with(bus_config, "mode=hardware", f"depth.model={tiny_models.depth_anything(tmp_path, head='metric')}",
                "depth.geometry=upright", f"depth.surface_model={bad}")
    node = DepthNode(cfg)
    try:
        with pytest.raises(models.ModelLoadError, match="not a surface network file"):
            node.setup()
    finally:
        node._health.close()
    with pytest.raises(ValueError, match="depth.surface_min_prob"):
        DepthNode(_with(bus_config, "depth.surface_min_prob=1.5"))
