"""`make demo` = `python -m vqace.demo`: both stages on a small setting, the summary it prints, what it writes."""

import json

from vqace.demo import main


def test_demo_converts_then_trains_and_reports_hold_baseline(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["--out", str(out), "--recordings", "3", "--seconds", "4", "--steps", "8"]) == 0
    printed = capsys.readouterr().out
    assert "LeRobot dataset at" in printed and "hold q_t" in printed and "validation L1" in printed
    assert "distinct 5-token sequences" in printed
    info = json.loads((out / "dataset" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 3 and info["fps"] == 50
    model = out / "tokenizer" / "model"
    assert (model / "config.json").is_file() and (model / "model.safetensors").is_file()
    training = json.loads((model / "training.json").read_text())
    val = training["split"]["val"]
    assert val and not set(val) & set(training["split"]["train"])  # held-out episodes, split by episode
