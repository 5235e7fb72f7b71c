"""Rendered datasets: poses, labels from the segmentation mask, depth maps, and
reading a folder back with corrupt files reported by name and skipped."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from dronesem.sim import dataset, worldgen  # noqa: E402
from dronesem.sim.world import load_floor_plan  # noqa: E402


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    plan = load_floor_plan(worldgen.write(7, root / "worlds" / "w.yaml"))
    poses = dataset.sample_poses(plan, np.random.default_rng(0), 12)
    dataset.render_plan(plan, root, "train", "w7", poses, width=96, height=72)
    walk = dataset.walk_poses(load_floor_plan("configs/world.yaml"), np.random.default_rng(1), 5)
    dataset.render_plan(load_floor_plan("configs/world.yaml"), root, "val", "paper", walk, sequence=0,
                        width=96, height=72)
    dataset.write_data_yaml(root, ["train", "val"])
    return root, plan, poses


def test_pad_share_sets_how_many_poses_face_the_pad_and_from_how_far(rendered):
    _, plan, _ = rendered
    poses = dataset.sample_poses(plan, np.random.default_rng(2), 60, pad_share=0.8, pad_max_m=6.0)
    pad = [p for p in poses if p.mode == "pad"]
    assert len(pad) >= 36  # ~48 expected
    far = [math.hypot(p.x - plan.pad.x, p.y - plan.pad.y) for p in pad]
    assert max(far) <= 6.0 + 1e-9 and min(far) >= 0.6 - 1e-9
    none = dataset.sample_poses(plan, np.random.default_rng(2), 40, pad_share=0.0)
    assert not [p for p in none if p.mode == "pad"]
    with pytest.raises(ValueError, match="pad_share 1.0"):
        dataset.sample_poses(plan, np.random.default_rng(2), 4, pad_share=1.0)


def test_poses_are_where_a_drone_flies(rendered):
    _, plan, poses = rendered
    assert len(poses) == 12
    for p in poses:
        assert 0.3 <= p.z <= 1.4 and 4.0 <= p.pitch_deg <= 24.0
        assert dataset.is_free(plan, p.x, p.y)
    walk = dataset.walk_poses(plan, np.random.default_rng(3), 30)
    steps = [math.hypot(a.x - b.x, a.y - b.y) for a, b in zip(walk, walk[1:])]
    assert max(steps) < 0.2 and all(dataset.is_free(plan, p.x, p.y) for p in walk)


def test_labels_from_the_mask():
    seg = np.full((40, 60), -1, np.int32)
    seg[10:20, 30:50] = 5  # a 20 x 10 px object
    seg[0:40, 0:2] = 6  # a sliver two pixels wide
    seg[30:32, 10:12] = 7  # four pixels
    boxes = dataset.boxes_from_seg(seg, {5: 3, 6: 1, 7: 2, 9: 0})
    np.testing.assert_allclose(boxes, [[3, 40 / 60, 15 / 40, 20 / 60, 10 / 40]])
    # Half of a box hidden behind an occluder is kept; a sliver of a large object is not.
    full = {5: (30.0, 10.0, 70.0, 20.0)}
    assert len(dataset.boxes_from_seg(seg, {5: 3}, full=full)) == 1
    assert len(dataset.boxes_from_seg(seg, {5: 3}, full={5: (0.0, 0.0, 60.0, 40.0)})) == 0


def test_layout_ultralytics_and_depth_trainer_read(rendered):
    import yaml

    root, _, _ = rendered
    data = yaml.safe_load((root / "data.yaml").read_text())
    assert data["names"][len(worldgen.CLASSES) - 1] == "landing_pad" and data["train"] == "images/train"
    good, bad = dataset.check_split(root, "train", need_depth=True)
    assert len(good) == 12 and not bad
    labelled = [it for it in good if len(it.boxes)]
    assert labelled  # the poses look at furniture and the pad
    for it in good:
        img = cv2.imread(str(it.image))
        d = dataset.read_depth_mm(it.depth)
        assert img.shape == (72, 96, 3) and d.shape == (72, 96)
        assert 0.05 < np.median(d[d > 0]) < 20
    meta = dataset.read_meta(root, "val")
    assert len(meta) == 5 and all(m["sequence"] == 0 for m in meta.values())
    m = next(iter(meta.values()))
    assert len(m["K"]) == 4 and len(m["pose"]) == 4 and "tof_front_m" in m
    seqs = list(dataset.iter_sequences(dataset.check_split(root, "val")[0], meta))
    assert len(seqs) == 1 and [meta[it.name]["frame"] for it in seqs[0]] == [0, 1, 2, 3, 4]


def test_each_pixel_is_labelled_by_the_surface_it_shows(rendered):
    """The surface map marks the floor where the depth is the floor plane's at the
    pose's camera height, walls and furniture above it; a map that does not fit its
    frame is refused."""
    root, _, _ = rendered
    good, _ = dataset.check_split(root, "val", need_depth=True)
    meta = dataset.read_meta(root, "val")
    seen = set()
    for it in good:
        d = dataset.read_depth_mm(it.depth)
        surf = dataset.read_surface(it.surface, d.shape)
        assert surf is not None and surf.shape == d.shape
        seen |= {dataset.SURFACES[k] for k in np.unique(surf)}
        m = meta[it.name]
        fx, fy, cx, cy = m["K"]
        phi = math.radians(m["pitch_deg"])
        h = m["pose"][2] + m["offset_up_m"]
        rows, cols = np.nonzero(surf == dataset.SURFACES.index("floor"))
        yn = (rows + 0.5 - cy) / fy
        plane = h / (yn * math.cos(phi) + math.sin(phi))
        near = plane < 4.0
        assert near.sum() > 20
        assert np.median(np.abs(d[rows, cols][near] - plane[near]) / plane[near]) < 0.03
    assert {"floor", "wall"} <= seen
    assert dataset.read_surface(good[0].surface, (10, 10)) is None


def test_corrupt_files_are_reported_by_name_and_skipped(rendered, tmp_path):
    import shutil

    root, _, _ = rendered
    copy = tmp_path / "data"
    shutil.copytree(root, copy)
    imgs = sorted((copy / "images" / "train").iterdir())
    imgs[0].write_bytes(b"\xff\xd8 not really a jpeg")
    (copy / "labels" / "train" / f"{imgs[1].stem}.txt").write_text("3 0.5 0.5 0.2\n")
    (copy / "labels" / "train" / f"{imgs[2].stem}.txt").write_text(f"{len(worldgen.CLASSES)} 0.5 0.5 0.2 0.2\n")
    (copy / "labels" / "train" / f"{imgs[3].stem}.txt").write_text("1 0.5 1.5 0.2 0.2\n")
    (copy / "depth" / "train" / f"{imgs[4].stem}.png").write_bytes(b"garbage")
    lines: list[str] = []
    good, bad = dataset.check_split(copy, "train", log=lines.append)
    assert len(good) == 7 and len(bad) == 5
    text = "\n".join(lines)
    for i in range(4):
        assert imgs[i].stem in text
    assert f"{imgs[4].stem}.png" in text and "depth map does not decode" in text
    assert "expected 5" in text and f"0..{len(worldgen.CLASSES) - 1}" in text and "normalised" in text
    assert not {it.name for it in good} & {p.stem for p in imgs[:5]}
    assert json.loads((copy / "meta" / "train.jsonl").read_text().splitlines()[0])["name"]


def test_make_dataset_check_reports_and_fails(rendered, tmp_path, capsys):
    import importlib.util
    import shutil

    root, _, _ = rendered
    copy = tmp_path / "d"
    shutil.copytree(root, copy)
    victim = sorted((copy / "images" / "val").iterdir())[0]
    victim.write_bytes(b"")
    spec = importlib.util.spec_from_file_location("make_dataset", "scripts/make_dataset.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check", str(copy)]) == 1
    out = capsys.readouterr().out
    assert str(victim) in out and "val: 4 frames readable, 1 skipped" in out
    assert mod.main(["--check", str(root)]) == 0


def test_meta_has_the_true_size_of_each_label(rendered):
    root, plan, _ = rendered
    meta = dataset.read_meta(root, "train")
    good, _ = dataset.check_split(root, "train")
    sizes = {(o.class_name, o.dims) for o in plan.objects}
    n = 0
    for it in good:
        objs = meta[it.name]["objects"]
        assert len(objs) == len(it.boxes)
        for row, o in zip(it.boxes, objs):
            assert worldgen.class_index(o["class"]) == int(row[0])
            if o["class"] != "landing_pad":
                assert (o["class"], tuple(o["dims"])) in {(c, tuple(round(v, 4) for v in d)) for c, d in sizes}
            n += 1
    assert n > 0
