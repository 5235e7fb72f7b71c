"""scripts/train_depth.py: several datasets joined, a start from a saved model, and the
loss's term for a frame's common scale (models/README.md, Depth Anything V2)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("pybullet")
torch = pytest.importorskip("torch")

import tiny_models  # noqa: E402

from dronesem.sim import dataset, worldgen  # noqa: E402
from dronesem.sim.world import load_floor_plan  # noqa: E402


def _script():
    spec = importlib.util.spec_from_file_location("train_depth", "scripts/train_depth.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def two_datasets(tmp_path_factory):
    roots = []
    for seed in (3, 4):
        root = tmp_path_factory.mktemp(f"data{seed}")
        plan = load_floor_plan(worldgen.write(seed, root / "worlds" / "w.yaml"))
        rng = np.random.default_rng(seed)
        dataset.render_plan(plan, root, "train", f"w{seed}", dataset.sample_poses(plan, rng, 3), width=96, height=72)
        dataset.render_plan(plan, root, "val", f"v{seed}", dataset.sample_poses(plan, rng, 2), width=96, height=72)
        roots.append(root)
    return roots


def test_training_joins_the_datasets_and_starts_from_a_saved_model(two_datasets, tmp_path):
    td = _script()
    init = tiny_models.depth_anything(tmp_path / "models", head="metric")
    out = tmp_path / "installed"
    rc = td.main(["--data", *map(str, two_datasets), "--init", str(init), "--steps", "2", "--batch", "2",
                  "--sizes", "70", "--eval-every", "1", "--eval-frames", "4", "--threads", "1",
                  "--abs-weight", "0.5", "--ema", "0.9", "--project", str(tmp_path / "train"), "--name", "t",
                  "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["train_frames"] == 6 and summary["val_frames"] == 4
    assert summary["init"] == str(init) and summary["abs_weight"] == 0.5 and len(summary["data"]) == 2
    assert summary["ema"] == 0.9
    # The start was the saved model's weights, not a fresh draw: the installed model has its shapes
    # and its config (a tiny 32-wide backbone, which build_model never makes).
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["backbone_config"]["hidden_size"] == 32 and cfg["depth_estimation_type"] == "metric"


def test_init_that_is_not_a_model_folder_is_one_clear_error(two_datasets, tmp_path):
    td = _script()
    with pytest.raises(SystemExit, match="not a Depth Anything folder"):
        td.main(["--data", str(two_datasets[0]), "--init", str(tmp_path), "--steps", "1",
                 "--project", str(tmp_path / "train"), "--out", str(tmp_path / "o")])
    relative = tiny_models.depth_anything(tmp_path / "models")  # a relative head
    with pytest.raises(SystemExit, match="relative head, not --head metric"):
        td.main(["--data", str(two_datasets[0]), "--init", str(relative), "--steps", "1",
                 "--project", str(tmp_path / "train"), "--out", str(tmp_path / "o")])


def test_the_scale_term_charges_a_common_scale_error_that_silog_half_forgives():
    td = _script()
    true_m = torch.rand(1, 8, 8) * 3 + 0.5
    disp, mask = 1.0 / true_m, torch.ones(1, 8, 8, dtype=torch.bool)
    exact, scaled = true_m, true_m * 1.3  # every pixel 30 % too far: the map's shape is right
    assert float(td.silog_loss(exact, disp, mask, abs_weight=0.5)) < 1e-3
    plain = float(td.silog_loss(scaled, disp, mask))
    with_term = float(td.silog_loss(scaled, disp, mask, abs_weight=0.5))
    assert plain == pytest.approx(np.sqrt(0.5) * np.log(1.3), rel=1e-3)
    assert with_term == pytest.approx(plain + 0.5 * np.log(1.3), rel=1e-3)
