"""benchmarks/results_tables.py: the results page's tables from a results folder."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "results_tables.py"


def _module():
    spec = importlib.util.spec_from_file_location("results_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(controller, scenario, success, **extra):
    row = {
        "controller": controller, "scenario": scenario, "n_agents": 3, "episodes": 32,
        "status": "ok", "success_rate": success, "collision_rate": 0.0,
        "violation_rate": 0.03125, "trapped_rate": 0.0, "livelock_rate": 0.5,
        "min_distance_ratio": 0.987, "obstacle_collision_rate": 0.0,
        "chattering": 12.34, "time_to_formation_s": None, "safe_rate": 1.0,
        "finish_rate": 0.5, "robot_success_rate": 0.25,
    }  # fmt: skip
    return row | extra


def test_the_tables_read_every_figure_from_the_summary(tmp_path):
    rows = [
        _row("a", "triangle", 0.59375),
        _row("b", "triangle", 1.0, obstacle_collision_rate=0.25),
        _row("a", "crowd10", 0.0),
        _row("b", "crowd10", 0.21875),
    ]
    (tmp_path / "summary.json").write_text(json.dumps({"rows": rows}))
    text = _module().tables(tmp_path)
    assert "| triangle | 3 | 32 | 59 | 100 |" in text
    assert "| crowd10 | 3 | 32 | 0 | 22 |" in text
    assert "0 / 3 / 0 / 50, 0.99 (obst. 25)" in text
    assert "12.3, -" in text
    assert "| crowd10 | 100 / 50 / 25 | 100 / 50 / 25 |" in text
    assert "rliable" not in text  # no aggregate.md in this folder


def test_a_folder_without_a_summary_is_refused_by_name(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        _module().main([str(tmp_path)])
    assert exit_.value.code == 2
    assert f"{tmp_path} has no summary.json" in capsys.readouterr().err
