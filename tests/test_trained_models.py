"""The networks trained in the simulator (models/yolo11n-sim.pt,
models/depth-anything-v2-sim/) ship with the project and are what mode sim
runs (docs/architecture.md §9). Fast: they are the defaults, the files are what
models/README.md says, and the reports name no path of the machine they were
trained on. Marked ``model`` (they load the real networks): the detector finds
the landing pad in renders of the paper's house, which training never saw, the
depth network's metres through the ToF fit are near the truth, and a
synchronous flight runs both networks instead of the stand-ins."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dronesem import models
from dronesem.config import load_config

ROOT = Path(__file__).resolve().parents[1]
YOLO = ROOT / "models" / "yolo11n-sim.pt"
YOLO_REPORT = ROOT / "models" / "yolo11n-sim-report"
DEPTH = ROOT / "models" / "depth-anything-v2-sim"
SURFACE = ROOT / "models" / "surface-unet-sim.pt"


def test_the_trained_networks_are_the_sim_defaults():
    sim = load_config(overrides=["mode=sim"])
    for role, path in (("detector", YOLO), ("depth", DEPTH), ("depth_surface", SURFACE)):
        st = models.status(sim, role)
        assert st.in_use == "model" and st.present, st.line
        assert Path(st.path).resolve() == path
    # The simulator's ground truth only when asked for; the paper's models elsewhere.
    gt = load_config(overrides=["mode=sim", "detector.ground_truth=true", "depth.ground_truth=true"])
    assert {models.status(gt, r).in_use for r in ("detector", "depth")} == {"standin"}
    hw = load_config(overrides=["mode=hardware"])
    assert models.configured_path(hw, "detector") == "models/yolo11n.pt"
    assert models.configured_path(hw, "depth") == "models/depth-anything-v2-small"


def test_the_committed_files_and_their_training_reports():
    assert 3e6 < YOLO.stat().st_size < 7e6  # YOLO11n without its optimizer state
    depth_bytes = sum(p.stat().st_size for p in DEPTH.iterdir())
    assert depth_bytes <= 20e6
    for f in ("config.json", "model.safetensors", "preprocessor_config.json", "log.csv", "loss.png",
              "train_summary.json"):
        assert (DEPTH / f).is_file(), f
    for f in ("results.csv", "args.yaml", "phases.png", "train_summary.json"):
        assert (YOLO_REPORT / f).is_file(), f
    det = json.loads((YOLO_REPORT / "train_summary.json").read_text())
    assert det["phases"] and det["phases"][0]["start"].startswith("yolo11n.yaml")  # from scratch
    for p in det["phases"]:
        assert p["command"].startswith("python scripts/train_detector.py") and p["seed"] == 0 and p["took_s"] > 0
    dep = json.loads((DEPTH / "train_summary.json").read_text())
    assert dep["command"].startswith("python scripts/train_depth.py") and dep["took_s"] > 0
    assert SURFACE.stat().st_size < 5e6  # 0.92 M float32 parameters: 3.7 MB
    surf = json.loads(SURFACE.with_suffix(".json").read_text())
    assert surf["command"].startswith("python scripts/train_surface.py") and surf["seed"] == 0 and surf["time_s"] > 0
    assert SURFACE.with_suffix(".png").is_file() and (SURFACE.parent / "surface-unet-sim-log.csv").is_file()
    # Nothing names the machine the networks were trained on.
    here = str(ROOT).encode()
    for f in [YOLO, *YOLO_REPORT.iterdir(), *DEPTH.iterdir(), SURFACE, SURFACE.with_suffix(".json")]:
        assert here not in f.read_bytes(), f


# --- the real networks -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pad_views(tmp_path_factory):
    """Renders of the paper's house from the hall's doorway and inside the guest
    room, looking at the "H" pad (10.0, 5.6), and a short flight through the hall."""
    pytest.importorskip("pybullet")
    from dronesem.sim import dataset
    from dronesem.sim.world import load_floor_plan

    root = tmp_path_factory.mktemp("paper")
    plan = load_floor_plan("configs/world.yaml")
    poses = []
    for x, y, z in ((7.9, 6.0, 1.0), (8.3, 5.0, 1.1), (8.4, 6.4, 0.9), (11.3, 4.6, 1.0), (8.6, 5.6, 1.2)):
        yaw = math.atan2(5.6 - y, 10.0 - x)
        poses.append(dataset.Pose(x, y, z, yaw, 10.0, "pad"))
    dataset.render_plan(plan, root, "val", "pad", poses, seed=0, sequence=0)
    walk = dataset.walk_poses(plan, np.random.default_rng([5, 1]), 12,
                              start=dataset.Pose(5.0, 5.0, 1.0, 0.3, 10.0, "walk"))
    dataset.render_plan(plan, root, "val", "walk", walk, seed=1, sequence=1)
    dataset.write_data_yaml(root, ["val"])
    return root


@pytest.mark.model
def test_the_trained_detector_finds_the_pad_in_the_held_out_house(pad_views):
    from dronesem.evaluation import perception

    r = perception.evaluate(load_config(overrides=["mode=sim"]), pad_views, do_depth=False, log=lambda m: None)
    d = r["detector"]
    assert Path(d["model"]).resolve() == YOLO
    assert d["per_class"]["landing_pad"]["ap50"] >= 0.8, d["per_class"]
    assert d["map50"] >= 0.4, d


@pytest.mark.model
def test_the_trained_depth_network_gives_metres(pad_views):
    """The shipped Depth Anything V2 has a metric head and its metres are near the truth."""
    from dronesem.evaluation import perception

    r = perception.evaluate(load_config(overrides=["mode=sim"]), pad_views, do_detector=False, log=lambda m: None)
    dp = r["depth"]
    assert Path(dp["model"]).resolve() == DEPTH
    # A metric head: depth.conversion auto takes its own metres, rescaled by the ToF near the beam.
    assert dp["head"] == "metric" and dp["conversion"] == "tof-local"
    assert dp["vs_truth"]["mae_cm"] <= 60.0, dp["vs_truth"]
    assert dp["vs_truth_aligned_per_frame"]["pearson_r"] >= 0.6, dp["vs_truth_aligned_per_frame"]
    assert dp["vs_truth"]["pearson_r_30_bins"] >= 0.6, dp["vs_truth"]
    assert dp["ms_per_frame"] < 2000
    # Depth by geometry (the default in mode sim) on the shipped surface U-Net: nearer the truth.
    assert dp["geometry"]["mode"] == "upright" and Path(dp["geometry"]["surface"]).resolve() == SURFACE
    alone = perception.evaluate(load_config(overrides=["mode=sim", "depth.geometry=none"]), pad_views,
                                do_detector=False, log=lambda m: None)["depth"]
    assert dp["vs_truth"]["mae_cm"] < 0.8 * alone["vs_truth"]["mae_cm"], (dp["vs_truth"], alone["vs_truth"])
    # Through the ToF fit instead, the metres come from the fit, not the fallback.
    fitted = perception.evaluate(load_config(overrides=["mode=sim", "depth.conversion=tof-fit"]), pad_views,
                                 do_detector=False, log=lambda m: None)["depth"]
    assert fitted["conversion"] == "tof-fit" and fitted["tof_fit_fallback_frames"] <= 0.2 * fitted["frames"], fitted
    assert fitted["vs_truth"]["mae_cm"] <= 80.0, fitted["vs_truth"]


@pytest.mark.model
def test_the_trained_surface_network_tells_floor_from_wall_in_the_held_out_house(pad_views):
    import cv2

    from dronesem.perception import surface_geometry as G
    from dronesem.perception.surface_net import SurfaceNet
    from dronesem.sim import dataset

    net = SurfaceNet(SURFACE)
    items, _ = dataset.check_split(pad_views, "val", need_depth=True, log=lambda m: None)
    inter, union = np.zeros(2), np.zeros(2)
    for it in items:
        img = cv2.imread(str(it.image))
        true = dataset.read_surface(it.surface, img.shape[:2])
        got = net(img, true.shape, 0.5)
        for k, c in enumerate((G.FLOOR, G.WALL)):
            inter[k] += np.sum((got == c) & (true == c))
            union[k] += np.sum((got == c) | (true == c))
    floor_iou, wall_iou = inter / union
    assert floor_iou >= 0.8 and wall_iou >= 0.85, (floor_iou, wall_iou)


@pytest.mark.model
@pytest.mark.timeout(600)
def test_a_synchronous_flight_runs_the_trained_networks():
    from dronesem.sim.sync import SyncTrial

    trial = SyncTrial(load_config(None, ["orchestrator.policy=rule", "mission.sync_s=5", "sim.seed=0"]))
    try:
        assert trial.detector.detector is not None and not trial.detector.standin
        assert trial.depth.model is not None and not trial.depth.standin
        assert trial.depth.surface is not None and trial.depth.geometry == "upright"
        trial.run(30.0)
        report = trial.report()
        det, dep = trial.detector.info, trial.depth.info
        fallbacks = trial.depth.errors.get("tof_fallback", 0)
    finally:
        trial.close()
    assert det["model"]["standin"] is False and det["detector"]["frames"] > 50
    assert dep["model"]["standin"] is False and dep["depth"]["kind"] == "metric"
    # depth by geometry ran on the last map (the camera's height known from the down ToF)
    assert dep["geometry"]["mode"] == "upright" and dep["depth"]["geometry"] is not None
    assert fallbacks == 0  # a metric network needs no ToF reading to give metres
    # tof-local, or its own metres on a frame whose front ToF saw nothing in range
    assert dep["depth"]["conversion"] in ("tof-local", "model") and dep["model"]["head"] == "metric"
    assert report["collisions"] == 0
