"""The worked example of docs/evaluation.md, "a few scenes, one label per scene", run as written:
a small CSV made here, the `stars` commands read from the document's example block."""

from __future__ import annotations

import csv
import json
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from stars.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "evaluation.md"
MOODS = ("calm", "rush", "wander")
SPEED = {"calm": 0.5, "rush": 1.6, "wander": 1.0}
ROBOT_SPEED = {"calm": 0.4, "rush": 1.4, "wander": 0.9}


def write_scenes_csv(path: Path, scenes: int = 9, seconds: float = 14.0, rate: float = 10.0) -> Path:
    """``scenes`` scenes at ``rate`` Hz: a robot (with heading) and three pedestrians (without),
    one graph label ``mood`` per scene (three scenes per mood); the mood sets how fast everyone
    walks (the robot too: the only signal that does not vary from scene to scene)."""
    rng = np.random.default_rng(14)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "time", "agent", "x", "y", "heading", "type", "graph_mood"])
        for s in range(scenes):
            mood = MOODS[s % 3]
            starts = rng.uniform(-4, 4, (3, 2))
            dirs = rng.uniform(-math.pi, math.pi, 3)
            for k in range(int(seconds * rate)):
                t = k / rate
                rx = ROBOT_SPEED[mood] * t + 0.05 * math.sin(t + s)
                w.writerow([f"scene{s}", f"{t:.2f}", "robot", f"{rx:.3f}", "0.000", "0.0", "robot", mood])
                for a in range(3):
                    v = SPEED[mood] * (1 + 0.3 * math.sin(0.5 * t + a))
                    x = starts[a, 0] + v * t * math.cos(dirs[a]) + rng.normal(0, 0.02)
                    y = starts[a, 1] + v * t * math.sin(dirs[a]) + rng.normal(0, 0.02)
                    w.writerow([f"scene{s}", f"{t:.2f}", f"p{a}", f"{x:.3f}", f"{y:.3f}", "", "human", mood])
    return path


def example_commands() -> list[list[str]]:
    """The ``stars`` lines of the fenced block after the ``worked-example`` marker."""
    text = DOC.read_text()
    block = re.search(r"<!-- worked-example -->\s*```\n(.*?)```", text, re.S)
    assert block, "docs/evaluation.md: no worked-example block"
    lines = [ln.strip() for ln in block.group(1).replace("\\\n", " ").splitlines()]
    return [shlex.split(ln)[1:] for ln in lines if ln.startswith("stars ")]


@pytest.mark.slow
def test_a_few_scenes_one_label_per_scene(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_scenes_csv(tmp_path / "scenes.csv")
    cmds = example_commands()
    assert [c[0] for c in cmds] == ["import", "evaluate", "evaluate", "evaluate"]
    for argv in cmds:
        extra = ["--no-progress"] if argv[0] == "evaluate" else []
        assert main(argv + extra) == 0, argv
    capsys.readouterr()
    reports = {name: tmp_path / "reports" / name for name in ("split", "logo", "kfold")}
    js = {k: json.loads((v / "results.json").read_text()) for k, v in reports.items()}
    md = {k: (v / "report.md").read_text() for k, v in reports.items()}
    # the store's split: one test scene, one mood of three; said, and the present-class macro F1 beside
    assert "mood: the test split holds 1 of the 3 classes" in md["split"]
    assert "Macro F1 over the classes present" in md["split"]
    # leave one scene out: every fold holds one mood; the headline is the pooled figure
    assert js["logo"]["headline"] == {"mood": "pooled"}
    assert "Headline: pooled" in md["logo"] and "9 of the 9 held-out groups hold one class only" in md["logo"]
    # repeated stratified group k-fold: pooled, with intervals over the 9 scenes
    assert js["kfold"]["headline"] == {"mood": "pooled"}
    ci = {i["method"]: i for i in js["kfold"]["intervals"] if i["fold"] == "pooled"}
    assert set(ci) == {"Weighted random", "Linear (raw)"} and ci["Linear (raw)"]["n_units"] == 9
    pooled = {s["method"]: s["mean"] for s in js["kfold"]["summary"]
              if s.get("fold") == "pooled" and s["metric"] == "macro_f1"}
    assert pooled["Linear (raw)"] > pooled["Weighted random"]  # speed is in the raw features
    for k, i in ci.items():
        assert i["lo"] <= pooled[k] <= i["hi"]
