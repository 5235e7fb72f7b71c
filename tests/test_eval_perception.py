"""`dronesem eval perception` on a tiny held-out set with tiny models in the real
formats: the report's fields, the matching and AP, the depth metrics through the
depth process's conversion, the size table, and the latency of a recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import tiny_models

pytest.importorskip("pybullet")

from dronesem.evaluation import perception  # noqa: E402
from dronesem.perception.priors import Priors  # noqa: E402
from dronesem.sim import dataset, worldgen  # noqa: E402
from dronesem.sim.world import load_floor_plan  # noqa: E402

FLIGHT = Path(__file__).parent / "data" / "sim_flight.dslog"


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    plan = load_floor_plan("configs/world.yaml")
    for k in range(2):
        poses = dataset.walk_poses(plan, np.random.default_rng([3, k]), 3)
        dataset.render_plan(plan, root, "val", f"paper_s{k:03d}", poses, seed=k, sequence=k, width=160, height=120)
    dataset.write_data_yaml(root, ["val"])
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return tiny_models.yolo(d, confident=True), tiny_models.depth_anything(d)


def test_matching_and_ap_are_ultralytics():
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)
    pred = np.array([[0, 0, 10, 10], [21, 21, 30, 30], [0, 0, 10, 10]], float)
    iou = perception.box_iou(gt, pred)
    assert iou[0, 0] == pytest.approx(1.0) and iou[1, 1] == pytest.approx(81 / 100)
    correct = perception.match(np.array([1, 2, 1]), np.array([1, 2]), iou)
    assert correct[0].all()  # exact
    assert correct[1, :7].all() and not correct[1, 7:].any()  # IoU 0.81: right up to 0.8
    assert not correct[2].any()  # a duplicate of a claimed box


def test_perfect_detections_give_map_1(heldout):
    class Truth:
        def __call__(self, paths, conf):
            out = []
            for p in paths:
                it = next(i for i in items if str(i.image) == p)
                xyxy = perception._xyxy(it.boxes, 160, 120)
                lab = it.boxes[:, 0].astype(int)
                out.append((xyxy, np.ones(len(lab)), lab, [worldgen.CLASSES[c] for c in lab]))
            return out

    items, _ = dataset.check_split(heldout, "val")
    r = perception.eval_detector(Truth(), items, worldgen.CLASSES)
    assert r["instances"] > 0 and r["map50"] == pytest.approx(0.995, abs=1e-3) and r["map50_95"] > 0.99  # 101-point AP
    # The same with true boxes for the sizes: the rules alone against the true sizes.
    s = perception.eval_sizes(None, items, dataset.read_meta(heldout, "val"), worldgen.CLASSES,
                              Priors.load("configs/priors.yaml"), 0.25, None)
    assert s["all"]["n"] > 0
    for c, v in s["per_class"].items():
        assert v["rule"] in ("prior", "plant", "person") and v["n"] > 0
        if c == "bed":  # the paper's bed is the prior's bed
            assert abs(v["mean_pct"]) < 1.0


def test_depth_metrics():
    acc = perception._Acc()
    t = np.linspace(0.5, 4.0, 100)
    acc.add(t * 1.1, t)
    r = acc.result()
    assert r["mae_cm"] == pytest.approx(100 * 0.1 * t.mean(), rel=1e-6)
    assert r["delta_1_25"] == 1.0 and r["pearson_r"] == pytest.approx(1.0)
    assert r["pearson_r_30_bins"] == pytest.approx(1.0)


def test_latency_of_a_recording():
    lat = perception.latency_record(str(FLIGHT))
    assert lat["source"].startswith("recording") and "sensors" in lat["stages"]
    assert all(v["median_ms"] >= 0 and v["n"] > 0 for v in lat["stages"].values())


def test_eval_perception_command_on_tiny_models(heldout, tiny, capsys, tmp_path):
    yolo, depth = tiny
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers()
    perception.register(sub)
    args = ap.parse_args(["perception", "--data", str(heldout), "--detector", str(yolo), "--depth", str(depth),
                          "--record", str(FLIGHT), "--json"])
    assert args.func(args) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    r = json.loads(last)
    assert r["frames"] == 6 and r["skipped"] == 0
    d = r["detector"]
    assert set(d) >= {"map50", "map50_95", "per_class", "model"} and 0.0 <= d["map50"] <= 1.0
    dp = r["depth"]
    assert dp["frames"] == 6 and dp["vs_truth"]["n"] > 0 and dp["vs_tof"]["n"] > 0
    for k in ("mae_cm", "rmse_cm", "delta_1_25", "pearson_r"):
        assert k in dp["vs_truth"] and k in dp["vs_truth_aligned_per_frame"]
    # A per-frame least-squares alignment is never worse in RMSE of inverse depth; in MAE it is
    # at least not far off what the ToF fit gives for a random network.
    assert dp["tof_vs_truth"]["mae_cm"] < 5.0  # the simulated ToF: ~1.4 cm
    assert r["sizes"]["boxes"] == "detector" and r["latency"]["stages"]
    # The table reads the same report.
    text = perception.format_table(r)
    assert "mAP50" in text and "simulator depth (as run)" in text and "latency per stage" in text


def test_the_depth_line_of_j_k_is_scored_for_error_and_jitter(heldout):
    """A metric 'network' that returns the truth scores 0 on J_k's depth line; one
    whose scale swings from frame to frame (as a per-frame ToF scale did) has the
    same mean error on every frame but a jitter the true change does not explain."""
    from dronesem.config import load_config

    items, _ = dataset.check_split(heldout, "val", need_depth=True, log=lambda m: None)
    meta = dataset.read_meta(heldout, "val")
    truth = {str(i.image): dataset.read_depth_mm(i.depth) for i in items}

    class Oracle:
        metric = True

        def __init__(self, gains):
            self.gains, self.k = gains, 0

        def __call__(self, bgr):
            # eval_depth reads each flight's frames in order: find this one by its pixels.
            it = next(i for i in items if np.array_equal(cv2.imread(str(i.image)), bgr))
            g = self.gains[self.k % len(self.gains)]
            self.k += 1
            return truth[str(it.image)] * g

    cfg = load_config(overrides=["depth.conversion=model"])
    exact, _ = perception.eval_depth(Oracle([1.0]), items, meta, cfg)
    assert exact["ahead_line"]["mae_cm"] == pytest.approx(0.0, abs=0.5)
    assert exact["ahead_line"]["jitter_cm"] == pytest.approx(0.0, abs=0.5)
    swing, _ = perception.eval_depth(Oracle([0.8, 1.2]), items, meta, cfg)
    assert swing["ahead_line"]["jitter_cm"] > 10.0 and swing["ahead_line"]["n"] == exact["ahead_line"]["n"] > 0


def test_a_bad_model_is_one_line(heldout, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    ap = argparse.ArgumentParser()
    perception.register(ap.add_subparsers())
    args = ap.parse_args(["perception", "--data", str(heldout), "--detector", str(bad), "--no-depth"])
    assert args.func(args) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and len(err.splitlines()) == 1


def test_object_distances_are_scored_and_the_floor_contact_places_boxes(heldout):
    """With a network's map the boxes standing on the floor are placed by their floor
    contact (detector.ground_contact: auto); on the simulator's map by its region depth.
    Both are scored against the true depth of each object's visible pixels."""
    from dronesem.config import load_config

    items, _ = dataset.check_split(heldout, "val", need_depth=True)
    meta = dataset.read_meta(heldout, "val")
    assert all("z_m" in o for m in meta.values() for o in m["objects"])
    truth = {it.name: dataset.read_depth_mm(it.depth) for it in items}
    short = {k: 0.6 * v for k, v in truth.items()}  # a network that places everything 40 % short
    args = (None, items, meta, worldgen.CLASSES, Priors.load("configs/priors.yaml"), 0.25)
    sim = perception.eval_sizes(*args, None)["distance"]
    assert not sim["floor_contact"] and sim["all"]["floor_share"] == 0.0
    assert sim["all"]["placed_mae_m"] < 0.15  # the true map's region median: near the truth
    net = perception.eval_sizes(*args, short)["distance"]
    assert net["floor_contact"] and net["all"]["floor_share"] > 0.3
    assert net["all"]["region_bias_m"] < -0.3  # what the short map alone would say
    assert net["all"]["placed_mae_m"] < 0.8 * net["all"]["region_mae_m"]
    never = perception.eval_sizes(*args, short, load_config(overrides=["detector.ground_contact=never"]))
    assert never["distance"]["all"]["floor_share"] == 0.0
    assert never["distance"]["all"]["placed_mae_m"] == pytest.approx(net["all"]["region_mae_m"], abs=1e-6)
    text = perception.format_table({"data": "x", "frames": 1, "skipped": 0, "sizes": {
        **perception.eval_sizes(*args, short), "boxes": "true boxes", "depth": "network"}, "latency": {}})
    assert "object distances" in text and "by floor" in text


def scaled_truth(heldout):
    """The held-out frames, a metric "network" that gives each frame's true map times
    a gain, and a config that takes its metres as they are."""
    from dronesem.config import load_config

    items, _ = dataset.check_split(heldout, "val", need_depth=True, log=lambda m: None)
    meta = dataset.read_meta(heldout, "val")
    truth = {cv2.imread(str(i.image)).tobytes(): dataset.read_depth_mm(i.depth) for i in items}

    class Scaled:
        metric = True

        def __init__(self, gain):
            self.gain = gain

        def __call__(self, bgr):
            return truth[bgr.tobytes()] * self.gain

    return items, meta, Scaled, load_config(overrides=["depth.conversion=model", "depth.floor_clamp=false"])


def test_what_the_shield_reads_is_scored_and_a_map_too_far_misses_surfaces(heldout):
    """The corridor ahead and the level scan the near memory keeps are read from the
    network's map as the depth process reads them and scored against the same reads
    of the true map: the truth scores 0; a map 30 % too far puts near surfaces out of
    place (the collisions), and one 30 % too near misses none."""
    items, meta, Scaled, cfg = scaled_truth(heldout)
    exact, _ = perception.eval_depth(Scaled(1.0), items, meta, cfg)
    far, _ = perception.eval_depth(Scaled(1.3), items, meta, cfg)
    near, _ = perception.eval_depth(Scaled(0.7), items, meta, cfg)
    for key in ("corridor_ahead", "near_scan"):
        assert exact[key]["n"] > 0 and exact[key]["mae_cm"] == pytest.approx(0.0, abs=0.5)
        assert exact[key]["over_far_share"] == 0.0
        assert far[key]["bias_cm"] > 5.0 and near[key]["bias_cm"] < -5.0
        assert near[key]["over_far_share"] == 0.0
    assert far["near_scan"]["over_far_share"] > 0.5
    assert "level scan" in perception.format_table({"data": "d", "frames": 1, "skipped": 0,
                                                     "depth": dict(far, model="m", input_size=1)})


def test_the_depth_error_is_split_by_surface_and_by_distance(heldout):
    """Where the MAE comes from: every surface's and every distance band's share of
    the pixels and part of the MAE, the parts adding up to the whole; a map 30 %
    too far is too far on every surface and in every band."""
    items, meta, Scaled, cfg = scaled_truth(heldout)
    r, _ = perception.eval_depth(Scaled(1.3), items, meta, cfg)
    mae = r["vs_truth"]["mae_cm"]
    for key in ("by_surface", "by_range"):
        parts = r[key]
        assert sum(v["part_cm"] for v in parts.values()) == pytest.approx(mae, abs=0.05)
        assert sum(v["share"] for v in parts.values()) == pytest.approx(1.0, abs=0.01)
        assert all(v["bias_cm"] > 0 and v["mae_cm"] == pytest.approx(v["bias_cm"], abs=0.01) for v in parts.values())
    assert {"floor", "wall"} <= set(r["by_surface"]) and r["frames_without_surface"] == 0
    assert list(r["by_range"]) == [n for n in perception.RANGE_NAMES if n in r["by_range"]]
    assert r["by_range"]["0.5-1 m"]["bias_cm"] < r["by_range"]["2-3 m"]["bias_cm"]  # 30 % of more
    text = perception.format_table({"data": "d", "frames": 1, "skipped": 0, "depth": dict(r, model="m", input_size=1)})
    assert "by surface" in text and "wall" in text and "by true distance" in text
    for it in items:
        it.surface = None
    old, _ = perception.eval_depth(Scaled(1.3), items, meta, cfg)
    assert old["by_surface"] == {} and old["frames_without_surface"] == len(items)
    assert "no surface map" in perception.format_table(
        {"data": "d", "frames": 1, "skipped": 0, "depth": dict(old, model="m", input_size=1)})


def test_depth_by_geometry_is_scored_with_the_renderers_labels(heldout):
    """``--surface truth``: a map 50 % too far everywhere, its floor and upright
    surfaces put by geometry from the renderer's labels, comes out far nearer the
    truth, and the report says how much of each map geometry put."""
    from dronesem.config import load_config

    items, _ = dataset.check_split(heldout, "val", need_depth=True, log=lambda m: None)
    meta = dataset.read_meta(heldout, "val")
    assert all(it.surface is not None for it in items)
    truth = {str(i.image): dataset.read_depth_mm(i.depth) for i in items}

    class TooFar:
        metric = True

        def __call__(self, bgr):
            it = next(i for i in items if np.array_equal(cv2.imread(str(i.image)), bgr))
            return truth[str(it.image)] * 1.5

    cfg = load_config(overrides=["depth.conversion=model", "depth.floor_clamp=false"])
    alone, _ = perception.eval_depth(TooFar(), items, meta, cfg)
    put, _ = perception.eval_depth(TooFar(), items, meta, cfg, surface="truth", geometry="upright")
    assert alone["geometry"] == {"mode": "none", "surface": None}
    g = put["geometry"]
    assert g["mode"] == "upright" and g["surface"] == "truth" and g["floor_share"] > 0.05 and g["wall_share"] > 0.1
    assert 0.0 <= g["extended_share"] < g["wall_share"], "walls put on their wall's line are counted apart"
    assert put["vs_truth"]["mae_cm"] < 0.5 * alone["vs_truth"]["mae_cm"], (put["vs_truth"], alone["vs_truth"])
    assert put["by_surface"]["floor"]["mae_cm"] < 5.0
