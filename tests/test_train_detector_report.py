"""scripts/train_detector.py's report: a phase trained from the installed
weights continues the installed report's phases instead of starting a new one."""

import importlib.util
import json


def load_script():
    spec = importlib.util.spec_from_file_location("train_detector", "scripts/train_detector.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_phase_from_the_installed_weights_keeps_the_earlier_phases(tmp_path):
    mod = load_script()
    weights, report = tmp_path / "yolo11n-sim.pt", tmp_path / "report"
    report.mkdir()
    earlier = [{"run": "runs/train/a", "start": "yolo11n.yaml (random weights)", "took_s": 10.0},
               {"run": "runs/train/b", "start": "runs/train/a/weights/last.pt", "took_s": 5.0}]
    (report / "train_summary.json").write_text(json.dumps({"phases": earlier}))
    (report / "results-a.csv").write_text("epoch,metrics/mAP50(B)\n1,0.5\n")
    (report / "results.csv").write_text("epoch,metrics/mAP50(B)\n1,0.6\n2,0.7\n")
    new = [{"run": "runs/train/c", "start": str(weights.resolve()), "took_s": 3.0}]
    phases, texts = mod.installed_phases(new, weights, report)
    assert phases == earlier
    assert set(texts) == {"a", "b"} and "0.7" in texts["b"]  # the last phase's results.csv is b's
    assert [r["metrics/mAP50(B)"] for r in mod.csv_rows(texts["b"])] == ["0.6", "0.7"]
    # Installed once while it went on, the run is not an earlier phase of itself.
    (report / "results-b.csv").write_text((report / "results.csv").read_text())
    (report / "results.csv").write_text("epoch,metrics/mAP50(B)\n1,0.8\n")
    with_c = earlier + [{"run": "runs/train/c", "start": str(weights.resolve()), "took_s": 1.0}]
    (report / "train_summary.json").write_text(json.dumps({"phases": with_c}))
    phases, texts = mod.installed_phases(new, weights, report)
    assert phases == earlier and set(texts) == {"a", "b"} and "0.7" in texts["b"]
    # A phase started anywhere else begins its own report.
    other = [{"run": "runs/train/c", "start": "runs/train/b/weights/last.pt", "took_s": 3.0}]
    assert mod.installed_phases(other, weights, report) == ([], {})
