"""formation-bench under faults and bad input: resume checks, lock, kill -9, errors.

Each test names the defect it guards against (issue "Reliability", items 1, 3, 9, 10;
issue "Ecosystem fit", items 4 and 6).
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import formation_env.bench
from formation_env.bench import (
    BenchConfig,
    ControllerSpec,
    FolderLocked,
    ResultsLayout,
    read_episodes,
    row_keys,
    run_benchmark,
    without_timing,
)
from formation_env.bench.aggregate import markdown_table, summary_row, wilson_interval
from formation_env.bench.cli import main
from formation_env.bench.provenance import git_commit, package_versions
from formation_env.bench.storage import atomic_write_text, hold_folder

TESTS = Path(__file__).resolve().parent
BENCH = Path(formation_env.bench.__file__).parent
assert (BENCH / "plots.py").is_file(), BENCH  # the checks below read these sources
P = ControllerSpec("p", "bench_helpers:Proportional")
R = ControllerSpec("r", "bench_helpers:Repulsive")
SHORT = {"max_cycles": 200}


def config(**overrides) -> BenchConfig:
    kwargs = dict(
        controllers=(P, R),
        scenarios=("pair", "triangle"),
        episodes=4,
        batch_size=2,
        env=SHORT,
    )
    kwargs.update(overrides)
    return BenchConfig(**kwargs)


def run(cfg, out, **kwargs):
    kwargs.setdefault("plots", False)
    kwargs.setdefault("progress", False)
    return run_benchmark(cfg, out=out, **kwargs)


def cli_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        filter(None, [str(TESTS), env.get("PYTHONPATH")])
    )
    return env


def lines(out: Path) -> list[bytes]:
    return (out / "episodes.jsonl").read_bytes().splitlines(keepends=True)


def comparable(out: Path) -> list[dict]:
    records = [
        {k: v for k, v in r.items() if k != "wall_s"}
        for r in read_episodes(out / "episodes.jsonl")
    ]
    return sorted(records, key=lambda r: (r["controller"], r["scenario"], r["episode"]))


# ------------------------------------------------------------- resume checks (1)
def test_resume_keeps_checking_controllers_a_later_run_left_out(tmp_path):
    run(config(), tmp_path)
    run(config(controllers=(P,)), tmp_path, resume=True)
    listed = [
        c["label"]
        for c in json.loads((tmp_path / "config.json").read_text())["controllers"]
    ]
    assert listed == ["p", "r"]  # not rewritten with this run's controllers only
    changed = config().with_params([("r", "gain", 1000.0)])
    with pytest.raises(ValueError, match="another label"):
        run(changed, tmp_path, resume=True)


def test_resume_without_config_json_refuses_records_of_another_seed(tmp_path):
    run(config(), tmp_path)
    (tmp_path / "config.json").unlink()
    before = (tmp_path / "episodes.jsonl").read_bytes()
    with pytest.raises(ValueError, match="seed"):
        run(config(seed=5), tmp_path, resume=True)
    assert (tmp_path / "episodes.jsonl").read_bytes() == before  # nothing changed
    with pytest.raises(ValueError, match="config_id"):
        run(config(env={"max_cycles": 150}), tmp_path, resume=True)
    # The same settings resume fine, checked record by record.
    again = run(config(), tmp_path, resume=True)
    assert again.episodes_run == 0


def test_resume_refuses_a_record_that_was_changed(tmp_path):
    run(config(), tmp_path)
    text = lines(tmp_path)
    record = json.loads(text[2])
    record["seed"] += 1
    text[2] = (json.dumps(record) + "\n").encode()
    (tmp_path / "episodes.jsonl").write_bytes(b"".join(text))
    with pytest.raises(ValueError, match="line 3 .* has seed"):
        run(config(), tmp_path, resume=True)


def test_corrupt_middle_line_keeps_the_later_records(tmp_path):
    full = run(config(), tmp_path / "full")
    out = tmp_path / "cut"
    run(config(), out)
    text = lines(out)
    total = len(text)
    bad = b'{"controller": "p", "scen\x00\xff garbage\n'
    text[3] = bad
    (out / "episodes.jsonl").write_bytes(b"".join(text))
    warnings: list[str] = []
    resumed = run(config(), out, resume=True, warn=warnings.append)
    assert resumed.episodes_run == 1  # only the damaged episode ran again
    assert len(warnings) == 1 and "line 4" in warnings[0]
    assert (out / "episodes.rejected.jsonl").read_bytes() == bad  # nothing lost
    assert len(lines(out)) == total
    assert without_timing(resumed.summary) == without_timing(full.summary)
    assert comparable(out) == comparable(tmp_path / "full")


def test_resume_into_an_empty_or_missing_folder_runs_everything(tmp_path):
    result = run(config(), tmp_path / "new", resume=True)
    assert result.episodes_run == 2 * (4 + 4)


# ------------------------------------------------------------- the folder (3, 6, 10)
def test_a_second_run_into_a_held_folder_is_refused(tmp_path, capsys):
    run(config(), tmp_path)
    with hold_folder(ResultsLayout(tmp_path)):
        with pytest.raises(FolderLocked, match="another formation-bench run"):
            run(config(), tmp_path, resume=True)
        status = main(
            [
                "--controllers",
                "p=bench_helpers:Proportional",
                "--scenarios",
                "pair",
                "--episodes",
                "1",
                "--out",
                str(tmp_path),
                "--resume",
                "--no-plots",
            ]
        )
        assert status == 2
        assert "another formation-bench run is writing" in capsys.readouterr().err
    assert run(config(), tmp_path, resume=True).episodes_run == 0  # released


def test_concurrent_processes_never_share_a_folder(tmp_path):
    out = tmp_path / "res"
    args = [sys.executable, "-m", "formation_env.bench", "--controllers", "p=bench_helpers:PidRecorder", "--param", "p.delay=0.02", "--scenarios", "pair", "--episodes", "2", "--env", "max_cycles=100", "--workers", "1", "--no-plots", "--no-progress", "--out", str(out), "--resume"]  # fmt: skip
    first = subprocess.Popen(
        args, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 60
    while not (out / "run.json").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    second = subprocess.run(args, env=cli_env(), capture_output=True, text=True)
    first.communicate(timeout=60)
    assert first.returncode == 0
    assert second.returncode == 2, second.stderr
    assert "another formation-bench run is writing" in second.stderr
    keys = [
        (r["controller"], r["scenario"], r["episode"])
        for r in map(json.loads, lines(out))
    ]
    assert sorted(keys) == [("p", "pair", 0), ("p", "pair", 1)]


def test_non_empty_out_needs_resume_or_overwrite(tmp_path, capsys):
    run(config(), tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty .*--resume.*--overwrite"):
        run(config(), tmp_path)
    argv = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair", "--episodes", "2", "--env", "max_cycles=100", "--no-plots", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 2
    assert "is not empty" in capsys.readouterr().err
    assert main(argv + ["--overwrite"]) == 0
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only our files go
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert [(r["controller"], r["scenario"]) for r in rows] == [("p", "pair")]
    assert {r["controller"] for r in read_episodes(tmp_path / "episodes.jsonl")} == {
        "p"
    }
    with pytest.raises(SystemExit):
        main(argv + ["--overwrite", "--resume"])


@pytest.mark.parametrize("make", ["file", "under_a_file"])
def test_out_that_is_no_folder_is_a_clear_error(tmp_path, capsys, make):
    target = tmp_path / "taken"
    target.write_text("x")
    out = target if make == "file" else target / "sub"
    status = main(
        [
            "--controllers",
            "p=bench_helpers:Proportional",
            "--scenarios",
            "pair",
            "--episodes",
            "1",
            "--out",
            str(out),
            "--no-plots",
        ]
    )
    err = capsys.readouterr().err
    assert status == 2
    assert "formation-bench: error:" in err and "Traceback" not in err
    assert target.read_text() == "x"


def test_unwritable_out_is_a_clear_error(tmp_path, capsys, monkeypatch):
    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    status = main(
        [
            "--controllers",
            "p=bench_helpers:Proportional",
            "--scenarios",
            "pair",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "ro"),
            "--no-plots",
        ]
    )
    err = capsys.readouterr().err
    assert status == 2
    assert "cannot write the results" in err and "Permission denied" in err


def test_every_row_failed_exits_non_zero(tmp_path, capsys):
    status = main(
        [
            "--controllers",
            "x=bench_helpers:broken_factory",
            "--scenarios",
            "pair",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--no-plots",
        ]
    )
    assert status == 1
    assert "no controller ran" in capsys.readouterr().err


def test_no_plots_prints_no_plots_path(tmp_path, capsys):
    argv = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair", "--episodes", "1", "--env", "max_cycles=50", "--out", str(tmp_path / "o"), "--no-plots"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "plots in" not in out and "summary.md" in out


def test_atomic_write_leaves_the_old_file_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    path.write_text("old")

    def boom(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="No space"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temp left


def test_a_full_disk_mid_run_keeps_what_was_written(tmp_path, monkeypatch, capsys):
    from formation_env.bench import writer

    real = writer.EpisodeWriter._episode
    calls = []

    def fail_after_three(self, record):
        calls.append(1)
        if len(calls) > 3:
            raise OSError(28, "No space left on device")
        real(self, record)

    monkeypatch.setattr(writer.EpisodeWriter, "_episode", fail_after_three)
    out = tmp_path / "o"
    argv = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "triangle", "--episodes", "6", "--batch-size", "2", "--env", "max_cycles=100", "--workers", "1", "--no-plots", "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "No space left" in err and "--resume" in err and "Traceback" not in err
    assert len(read_episodes(out / "episodes.jsonl")) == 3
    monkeypatch.setattr(writer.EpisodeWriter, "_episode", real)
    assert main(argv + ["--resume"]) == 0
    assert len(read_episodes(out / "episodes.jsonl")) == 6


# ------------------------------------------------------------- kill -9 (10)
def _cli(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "formation_env.bench", "--controllers", "p=bench_helpers:Proportional", "r=bench_helpers:Repulsive", "--scenarios", "pair", "triangle", "--episodes", "6", "--batch-size", "2", "--env", "max_cycles=300", "--no-progress", "--out", str(out), *extra]  # fmt: skip


def _kill_and_resume(out: Path, delay: float, workers: str) -> dict:
    proc = subprocess.Popen(_cli(out, "--workers", workers, "--resume"), env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    time.sleep(delay)
    proc.kill()  # SIGKILL: no handler, no cleanup
    proc.wait(timeout=30)
    subprocess.run(_cli(out, "--workers", workers, "--resume"), env=cli_env(), check=True, capture_output=True)  # fmt: skip
    return json.loads((out / "summary.json").read_text())


def _kill_points(count: int, workers: str, tmp_path: Path) -> None:
    full = tmp_path / "full"
    started = time.monotonic()
    subprocess.run(_cli(full, "--workers", workers), env=cli_env(), check=True, capture_output=True)  # fmt: skip
    duration = time.monotonic() - started
    expected = without_timing(json.loads((full / "summary.json").read_text()))
    rng = random.Random(f"kill-9-{count}-{workers}")
    for k in range(count):
        out = tmp_path / f"cut{k}"
        delay = rng.uniform(0.2, 1.0) * duration  # past the imports, mostly
        got = _kill_and_resume(out, delay, workers)
        assert without_timing(got) == expected, f"killed after {delay:.2f} s"
        assert comparable(out) == comparable(full), f"killed after {delay:.2f} s"


def test_kill_9_at_random_points_then_resume_equals_an_uninterrupted_run(tmp_path):
    _kill_points(1, "1", tmp_path)


@pytest.mark.slow
def test_kill_9_at_many_points_with_workers(tmp_path):
    _kill_points(6, "2", tmp_path)


# ------------------------------------------------------------- workers (9)
def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_exit_with_a_sigkilled_parent(tmp_path):
    pids = tmp_path / "pids"
    pids.mkdir()
    args = [sys.executable, "-m", "formation_env.bench", "--controllers", "p=bench_helpers:PidRecorder", "--param", f"p.pid_dir={json.dumps(str(pids))}", "--param", "p.delay=0.05", "--scenarios", "pair", "triangle", "--episodes", "4", "--batch-size", "1", "--env", "max_cycles=2000", "--workers", "2", "--no-plots", "--no-progress", "--out", str(tmp_path / "o")]  # fmt: skip
    proc = subprocess.Popen(
        args, env=cli_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2:
        workers = [int(p.name) for p in pids.iterdir() if int(p.name) != proc.pid]
        time.sleep(0.05)
    assert len(workers) == 2, "the workers did not start"
    assert all(_alive(pid) for pid in workers)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in workers), "workers outlived their parent"


# ------------------------------------------------------------- results (issue 8, 4)
def test_wilson_interval_known_values():
    assert wilson_interval(0, 0) is None
    low, high = wilson_interval(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-4) and high == pytest.approx(
        0.7634, abs=1e-4
    )
    assert wilson_interval(0, 10) == [0.0, pytest.approx(0.2775, abs=1e-4)]
    assert wilson_interval(10, 10) == [pytest.approx(0.7225, abs=1e-4), 1.0]
    low, high = wilson_interval(31, 32)
    assert low < 31 / 32 < high <= 1.0


def test_every_rate_has_its_interval_in_rows_and_table(tmp_path):
    result = run(config(), tmp_path)
    from formation_env.metrics import episode_metrics

    # The rates are the metrics aggregated as rates (a "safe_rate" is a mean).
    rates = [m.row_key for m in episode_metrics() if m.aggregate == "rate"]
    assert {"success_rate", "collision_rate", "violation_rate", "trapped_rate"} <= set(
        rates
    )
    for row in result.summary["rows"]:
        for key in rates:
            low, high = row[f"{key}_ci95"]
            assert 0.0 <= low <= row[key] <= high <= 1.0
    table = (tmp_path / "summary.md").read_text()
    row = result.summary["rows"][0]
    low, high = row["success_rate_ci95"]
    assert (
        f"{100 * row['success_rate']:.0f} [{100 * low:.0f}, {100 * high:.0f}]" in table
    )


def test_a_metric_registered_in_a_test_appears_in_a_benchmark_row(tmp_path):
    from formation_env.metrics import Metric, register_metric, unregister_metric

    metric = Metric(
        "heading_spread_max",
        "largest spread of the headings",
        "rad",
        aggregate="max",
        accumulate="max",
        step=lambda view: np.ptp(view.poses[..., 2], axis=1),
    )
    register_metric(metric)
    try:
        result = run(config(controllers=(P,), scenarios=("triangle",)), tmp_path)
        (row,) = result.summary["rows"]
        assert "heading_spread_max" in row_keys()
        records = read_episodes(tmp_path / "episodes.jsonl")
        values = [r["heading_spread_max"] for r in records]
        assert all(v is not None and v >= 0 for v in values)
        assert row["heading_spread_max"] == pytest.approx(max(values))
        assert "heading spread max [rad]" in (tmp_path / "summary.md").read_text()
    finally:
        unregister_metric("heading_spread_max")
    assert "heading_spread_max" not in row_keys()


def test_a_row_over_records_without_a_metric_leaves_it_out():
    base = {"success": True, "collision": False, "violation": False, "trapped": False, "length": 10, "wall_s": 1.0}  # fmt: skip
    records = [
        {**base, "episode": 0, "livelock": None},
        {**base, "episode": 1, "livelock": True},
    ]
    row = summary_row("c", "s", 2, records)
    if "livelock_rate" in row:
        assert row["livelock_rate"] == 1.0  # over the one episode that reports it
    assert row["success_rate"] == 1.0
    assert markdown_table([row])


def test_run_json_records_provenance_and_model_hashes(tmp_path):
    model = tmp_path / "model.zip"
    model.write_bytes(b"weights")
    spec = ControllerSpec("m", "bench_helpers:WithModel", {"model": str(model)})
    run(config(controllers=(P, spec), scenarios=("pair",)), tmp_path / "o")
    info = json.loads((tmp_path / "o" / "run.json").read_text())
    prov = info["provenance"]
    assert prov["formation_env_version"]
    assert set(prov["packages"]) == {
        "numpy",
        "gymnasium",
        "pettingzoo",
        "torch",
        "stable-baselines3",
    }
    assert prov["packages"] == package_versions(prov["packages"])
    assert prov["git"] is None or len(prov["git"]["commit"]) == 40
    assert prov["models"] == [
        {
            "controller": "m",
            "scenario": "pair",
            "path": str(model),
            "sha256": hashlib.sha256(b"weights").hexdigest(),
        }
    ]
    assert info["status"] == "finished" and info["wall_s"] > 0


def test_git_commit_is_none_without_git_or_outside_a_repository(tmp_path, monkeypatch):
    assert git_commit(tmp_path) is None  # not a repository
    monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
    assert git_commit() is None


# ------------------------------------------------------------- layout (issue 12, 4)
def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_plots_do_not_import_the_benchmark_and_file_names_live_in_layout():
    assert "formation_env.bench.benchmark" not in _imports(BENCH / "plots.py")
    for path in BENCH.glob("*.py"):
        if path.name == "layout.py":
            continue
        text = path.read_text()
        for name in ('"episodes.jsonl"', '"config.json"', '"summary.json"', '"run.json"', '"errors.jsonl"', '"traces"'):  # fmt: skip
            assert name not in text, f"{path.name} spells {name}; use layout"


def test_labels_that_differ_only_in_odd_characters_keep_separate_traces(tmp_path):
    a = ControllerSpec("a/b", "bench_helpers:Proportional")
    b = ControllerSpec("a_b", "bench_helpers:Repulsive")
    run(
        config(controllers=(a, b), scenarios=("pair",), episodes=1, trace_episodes=1),
        tmp_path,
    )
    assert len(list((tmp_path / "traces").glob("*.npz"))) == 2


def test_half_written_files_of_a_killed_run_are_cleared_on_resume(tmp_path):
    run(config(), tmp_path)
    litter = [tmp_path / ".summary.json.123.abcd.tmp", tmp_path / "traces" / ".p__pair__0000.npz.123.abcd.tmp"]  # fmt: skip
    for path in litter:
        path.write_bytes(b"half")
    run(config(), tmp_path, resume=True)
    assert not any(path.exists() for path in litter)
