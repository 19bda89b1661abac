"""The main job tells the truth about its time: progress in robot-steps, lines in logs,
the whole folder counted after a resume, a speed table per controller."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("baselines")

from formation_env.bench import plan, writer  # noqa: E402
from formation_env.bench.aggregate import speed_table  # noqa: E402
from formation_env.bench.cli import main  # noqa: E402


def test_progress_lines_count_work_and_reach_the_end(capsys, monkeypatch):
    monkeypatch.setattr(writer.ProgressLines, "interval", 0.0)
    lines = writer.ProgressLines(1000)
    lines.update(250)
    lines.update(750)
    err = capsys.readouterr().err.splitlines()
    assert "25.0% of 0.0 M robot-steps" in err[0]
    assert "100.0%" in err[-1] and "0s left" in err[-1]


def test_a_log_gets_progress_lines_and_the_final_line_counts_the_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(writer.ProgressLines, "interval", 0.0)
    out = tmp_path / "r"
    args = ["--controllers", "vector_field", "khatib", "--scenarios", "pair", "triangle",
            "--episodes", "3", "--env", "max_cycles=60", "--out", str(out), "--workers", "1",
            "--no-plots"]  # fmt: skip
    main(args + ["--controllers", "vector_field", "khatib"])
    first = capsys.readouterr()
    assert "robot-steps" in first.err  # stderr is no terminal under pytest
    assert "12 episodes in the folder," in first.out
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    # one more episode per row on resume: the last line counts all 16, 4 run now
    main([a if a != "3" else "4" for a in args] + ["--resume"])
    second = capsys.readouterr().out
    assert "16 episodes in the folder (4 run now)" in second
    table = speed_table(records, ["vector_field", "khatib"])
    assert table.splitlines()[1].startswith("vector_field")
    assert table.splitlines()[2].startswith("khatib")


def test_heavy_and_light_chunks_alternate():
    order = plan.interleave([2, 30, 3, 10, 5], weight=float)
    assert order == [30, 2, 10, 3, 5]
