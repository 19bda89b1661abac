"""formation-bench: outputs, fairness, determinism, resume, workers, Ray, failures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from formation_env.bench import (
    ROW_KEYS,
    BenchConfig,
    ControllerSpec,
    read_episodes,
    run_benchmark,
    without_timing,
)
from formation_env.bench import benchmark as bench_module
from formation_env.bench import plan as plan_module
from formation_env.bench.aggregate import summary_row
from formation_env.bench.cli import main
from formation_env.metrics import episode_metrics
from formation_env.policy import resolve

TESTS = Path(__file__).resolve().parent
P = ControllerSpec("p", "bench_helpers:Proportional")
R = ControllerSpec("r", "bench_helpers:Repulsive")
# Short episodes keep the tests fast; the logic does not depend on their length.
SHORT = {"max_cycles": 300}


def small_config(**overrides) -> BenchConfig:
    kwargs = dict(
        controllers=(P, R),
        scenarios=("paper_exp2", "saddle_trap", "triangle"),
        episodes=6,
        batch_size=4,
        env=SHORT,
    )
    kwargs.update(overrides)
    return BenchConfig(**kwargs)


def run(config, out, **kwargs):
    kwargs.setdefault("plots", False)
    kwargs.setdefault("progress", False)
    return run_benchmark(config, out=out, **kwargs)


def episode_lines(out: Path) -> list[dict]:
    return [
        json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()
    ]


def comparable_episodes(out: Path) -> list[dict]:
    records = [
        {k: v for k, v in r.items() if k != "wall_s"} for r in episode_lines(out)
    ]
    return sorted(records, key=lambda r: (r["controller"], r["scenario"], r["episode"]))


def cli_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        filter(None, [str(TESTS), env.get("PYTHONPATH")])
    )
    return env


# ------------------------------------------------------------------ outputs
def test_quick_writes_every_file_with_the_promised_keys(tmp_path, capsys):
    out = tmp_path / "res"
    status = main(
        [
            "--quick",
            "--controllers",
            "p=bench_helpers:Proportional",
            "r=bench_helpers:Repulsive",
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert status == 0
    for name in (
        "episodes.jsonl",
        "summary.json",
        "summary.md",
        "config.json",
        "run.json",
    ):
        assert (out / name).is_file(), name
    scenarios = ("paper_exp2", "saddle_trap", "triangle")
    records = episode_lines(out)
    # paper_exp2 has a fixed start: one episode; the others run --quick's 4.
    assert len(records) == 2 * (1 + 4 + 4)
    for record in records:
        names = [m.name for m in episode_metrics()]
        for key in ("controller", "scenario", "episode", "seed", "config_id", *names):
            assert key in record, key
    rows = json.loads((out / "summary.json").read_text())["rows"]
    assert [(r["controller"], r["scenario"]) for r in rows] == [
        (c, s) for s in scenarios for c in ("p", "r")
    ]
    for row in rows:
        assert set(ROW_KEYS) <= set(row)
        assert list(row)[: len(ROW_KEYS)] == list(ROW_KEYS)
        assert row["status"] == "ok"
        assert row["episodes"] == (1 if row["scenario"] == "paper_exp2" else 4)
        for key in ("success_rate", "collision_rate", "violation_rate", "trapped_rate"):
            assert 0.0 <= row[key] <= 1.0
            low, high = row[f"{key}_ci95"]
            assert 0.0 <= low <= row[key] <= high <= 1.0
        assert row["steps_per_s"] > 0
    table = (out / "summary.md").read_text()
    for header in (
        "success [%]",
        "min dist / d [-]",
        "final error [mm]",
        "time to formation [s]",
        "chattering [1/s]",
        "steps/s [1/s]",
    ):
        assert header in table
    plots = out / "plots"
    for name in ("rates.png", "min_distance.png", "time_to_formation.png"):
        assert (plots / name).stat().st_size > 1000, name
    for scenario in scenarios:
        assert (plots / "trajectories" / f"{scenario}.png").is_file()
    run_info = json.loads((out / "run.json").read_text())
    assert run_info["wall_s"] > 0 and run_info["machine"]["cores"] >= 1
    assert run_info["status"] == "finished"
    assert "numpy" in run_info["provenance"]["packages"]
    printed = capsys.readouterr().out
    assert "Success rate" in printed and "plots in" in printed


def test_summary_rows_follow_the_design_rules():
    def rec(e, success, ttf, ratio, err, collision=False):
        return {
            "episode": e,
            "success": success,
            "collision": collision,
            "violation": ratio < 0.98,
            "trapped": not success and not collision,
            "min_distance_ratio": ratio,
            "final_error_m": err,
            "time_to_formation_s": ttf,
            "control_effort": e,
            "chattering": 2 * e,
            "path_length_m": 3 * e,
            "length": 100,
            "wall_s": 0.5,
        }

    records = [
        rec(0, True, 2.0, 1.1, 0.001),
        rec(1, True, 4.0, 0.9, 0.003),
        rec(2, False, None, 0.5, 0.2, collision=True),
        rec(3, True, 3.0, 1.2, 0.002),
    ]
    row = summary_row("c", "s", 2, records[::-1])
    assert row["episodes"] == 4
    assert row["success_rate"] == 0.75
    assert row["collision_rate"] == 0.25
    assert row["violation_rate"] == 0.5
    assert row["trapped_rate"] == 0.0
    assert row["min_distance_ratio"] == 0.5  # the worst episode
    assert row["time_to_formation_s"] == 3.0  # median over the successful ones
    assert row["final_error_m"] == pytest.approx(0.0025)  # median over all
    assert row["control_effort"] == 1.5
    assert row["steps_per_s"] == pytest.approx(400 / 2.0)
    none = summary_row("c", "s", 2, [rec(0, False, None, 0.5, 0.2)])
    assert none["time_to_formation_s"] is None
    empty = summary_row("c", "s", 2, [], status="failed", error="boom")
    assert empty["episodes"] == 0 and empty["success_rate"] is None


# ------------------------------------------------------------------ fairness
def test_every_controller_gets_the_same_seeds_and_initial_states(tmp_path):
    out = tmp_path / "res"
    config = small_config(scenarios=("triangle",), episodes=6, trace_episodes=5)
    run(config, out)
    records = episode_lines(out)
    for record in records:
        assert record["seed"] == config.seed + record["episode"]
    for e in range(5):
        starts = []
        for label in ("p", "r"):
            with np.load(bench_module.trace_path(out, label, "triangle", e)) as trace:
                starts.append(trace["poses"][0])
        np.testing.assert_array_equal(starts[0], starts[1])
    # Episode e of the benchmark is parallel_env(...).reset(seed=seed + e).
    import formation_env

    env = formation_env.parallel_env(scenario="triangle")
    env.reset(seed=config.seed + 4)
    np.testing.assert_allclose(starts[0], env.state().reshape(3, 3), atol=1e-6)


def test_same_seed_same_summary_other_seed_other_summary(tmp_path):
    config = small_config()
    a = run(config, tmp_path / "a").summary
    b = run(config, tmp_path / "b").summary
    assert without_timing(a) == without_timing(b)
    assert json.loads((tmp_path / "a" / "summary.json").read_text()) == a
    c = run(small_config(seed=100), tmp_path / "c").summary
    assert without_timing(c) != without_timing(a)


# ------------------------------------------------------------------ resume
def test_interrupted_run_resumed_equals_uninterrupted_run(tmp_path):
    config = small_config()
    full = run(config, tmp_path / "full")
    out = tmp_path / "cut"
    seen = []

    def interrupt(record):
        seen.append(record)
        if len(seen) == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(config, out, on_episode=interrupt)
    assert len(episode_lines(out)) == 5  # nothing finished was lost
    # A write torn by the interrupt must not break the resume.
    with open(out / "episodes.jsonl", "a") as handle:
        handle.write('{"controller": "p", "scen')
    resumed = run(config, out, resume=True)
    assert resumed.episodes_run == len(episode_lines(tmp_path / "full")) - 5
    keys = [(r["controller"], r["scenario"], r["episode"]) for r in episode_lines(out)]
    assert len(keys) == len(set(keys))  # no episode repeated
    assert comparable_episodes(out) == comparable_episodes(tmp_path / "full")
    assert without_timing(resumed.summary) == without_timing(full.summary)
    again = run(config, out, resume=True)  # nothing left to do
    assert again.episodes_run == 0
    assert without_timing(again.summary) == without_timing(full.summary)


def test_cli_survives_sigint_and_resumes(tmp_path):
    out = tmp_path / "res"
    args = [
        sys.executable,
        "-m",
        "formation_env.bench",
        "--controllers",
        "p=bench_helpers:Proportional",
        "r=bench_helpers:Repulsive",
        "--scenarios",
        "triangle",
        "square",
        "--episodes",
        "48",  # 192 episodes: enough left after the third that the signal lands
        "--batch-size",
        "2",
        "--workers",
        "1",
        "--env",
        "max_cycles=400",
        "--no-plots",
        "--no-progress",
        "--out",
        str(out),
    ]
    # A shell that starts a job in the background without job control makes it ignore
    # SIGINT, and Python keeps an ignored SIGINT ignored: give the child the default
    # disposition, as a terminal's Ctrl-C finds it.
    proc = subprocess.Popen(
        args,
        env={**cli_env(), "PYTHONFAULTHANDLER": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 60
    episodes = out / "episodes.jsonl"
    while time.monotonic() < deadline and proc.poll() is None:
        if episodes.exists() and len(episodes.read_bytes().splitlines()) >= 3:
            break
        time.sleep(0.02)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        # Seen once in CI, never reproduced: take every thread's stack with it
        # (faulthandler prints them on SIGABRT) before failing.
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate(timeout=30)
        pytest.fail(f"no exit within 60 s of SIGINT; stderr:\n{err.decode()[-8000:]}")
    assert proc.returncode == 130, err.decode()
    assert b"--resume" in err
    cut = len(read_episodes(episodes))
    assert 3 <= cut < 192
    subprocess.run(args + ["--resume"], env=cli_env(), check=True, capture_output=True)
    full = tmp_path / "full"
    subprocess.run(
        args[:-1] + [str(full)], env=cli_env(), check=True, capture_output=True
    )
    assert comparable_episodes(out) == comparable_episodes(full)
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((full / "summary.json").read_text())
    assert without_timing(a) == without_timing(b)


def test_resume_refuses_other_settings(tmp_path):
    run(small_config(), tmp_path)
    with pytest.raises(ValueError, match="other settings"):
        run(small_config(seed=7), tmp_path, resume=True)
    changed = small_config().with_params([("p", "gain", 1.0)])
    with pytest.raises(ValueError, match="another label"):
        run(changed, tmp_path, resume=True)


def test_resume_extends_a_run_with_more_episodes(tmp_path):
    run(small_config(episodes=3), tmp_path / "a")
    extended = run(small_config(episodes=6), tmp_path / "a", resume=True)
    fresh = run(small_config(episodes=6), tmp_path / "b")
    assert without_timing(extended.summary) == without_timing(fresh.summary)


# ------------------------------------------------------------------ scale out
def test_worker_counts_give_identical_results(tmp_path):
    config = small_config()
    one = run(config, tmp_path / "one", workers=1)
    two = run(config, tmp_path / "two", workers=2)
    assert without_timing(one.summary) == without_timing(two.summary)
    assert comparable_episodes(tmp_path / "one") == comparable_episodes(
        tmp_path / "two"
    )


def test_ray_backend_gives_identical_results(tmp_path):
    ray = pytest.importorskip("ray")
    config = small_config()
    local = run(config, tmp_path / "local", workers=1)
    # The test's helper controllers must import in the Ray workers too.
    path = os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        runtime_env={"env_vars": {"PYTHONPATH": path}},
    )
    try:
        remote = run(config, tmp_path / "ray", backend="ray")
    finally:
        ray.shutdown()
    assert without_timing(remote.summary) == without_timing(local.summary)
    assert comparable_episodes(tmp_path / "ray") == comparable_episodes(
        tmp_path / "local"
    )


# ------------------------------------------------------------------ failures
def test_a_failing_controller_does_not_sink_the_run(tmp_path):
    config = small_config(
        controllers=(
            P,
            ControllerSpec("boom", "bench_helpers:Exploding", {"after": 20}),
            ControllerSpec("nobuild", "bench_helpers:broken_factory"),
        )
    )
    result = run(config, tmp_path, workers=2)
    rows = {(r["controller"], r["scenario"]): r for r in result.summary["rows"]}
    for scenario in config.scenarios:
        ok = rows[("p", scenario)]
        assert ok["status"] == "ok" and ok["episodes"] == config.episodes_for(scenario)
        assert rows[("boom", scenario)]["status"] == "failed"
        assert "controller bug" in rows[("boom", scenario)]["error"]
        assert rows[("nobuild", scenario)]["status"] == "failed"
        assert "cannot build" in rows[("nobuild", scenario)]["error"]
    errors = [
        json.loads(x) for x in (tmp_path / "errors.jsonl").read_text().splitlines()
    ]
    assert {e["controller"] for e in errors} == {"boom"}
    table = (tmp_path / "summary.md").read_text()
    assert "- boom: failed (RuntimeError: controller bug" in table
    assert "- nobuild: failed (RuntimeError: cannot build" in table


def test_unloadable_entry_point_is_skipped_with_a_note(tmp_path, monkeypatch):
    ghost = metadata.EntryPoint(
        "ghost", "no_such_package.presets:ghost", "formation_env.controllers"
    )
    installed = {"ghost": ghost}
    monkeypatch.setattr(plan_module, "available_controllers", lambda: installed)
    config = small_config(controllers=(P, ControllerSpec("ghost", "ghost")))
    result = run(config, tmp_path, plots=True)
    rows = [r for r in result.summary["rows"] if r["controller"] == "ghost"]
    assert rows and all(
        r["status"] == "unavailable" and r["episodes"] == 0 for r in rows
    )
    assert "No module named 'no_such_package'" in rows[0]["error"]
    table = (tmp_path / "summary.md").read_text()
    assert "- ghost: not available (entry point" in table
    assert "| ghost |" not in table.split("### All metrics")[1]
    assert bench_module.default_controllers() == ["ghost"]


def test_user_controller_given_as_module_class_runs(tmp_path):
    out = tmp_path / "res"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "formation_env.bench",
            "--controllers",
            "bench_helpers:Proportional",
            "--scenarios",
            "triangle",
            "--episodes",
            "2",
            "--env",
            "max_cycles=200",
            "--param",
            "bench_helpers:Proportional.gain=1.5",
            "--no-plots",
            "--out",
            str(out),
        ],
        env=cli_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    assert "triangle" in done.stdout
    (row,) = json.loads((out / "summary.json").read_text())["rows"]
    assert row["controller"] == "bench_helpers:Proportional"
    assert row["status"] == "ok" and row["episodes"] == 2
    assert row["params"] == {"gain": 1.5}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--param", "gain=3"], "CONTROLLER.KEY=VALUE"),
        (["--param", "q.gain=3"], "not among the benchmarked"),
        (["--scenarios", "trianglee"], "Did you mean 'triangle'"),
        (["--controllers", "no_such_controller"], "unknown controller"),
        (["--episodes", "0"], "episodes must be an integer >= 1"),
    ],
)
def test_bad_options_fail_with_a_clear_message(argv, message, capsys, tmp_path):
    base = ["--controllers", "p=bench_helpers:Proportional", "--out", str(tmp_path)]
    if argv[0] == "--controllers":
        base = ["--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exit_info:
        main(base + argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


# ------------------------------------------------------------------ extras
def test_render_writes_a_video(tmp_path):
    pytest.importorskip("pygame")
    pytest.importorskip("PIL")
    path = tmp_path / "v.gif"
    status = main(
        [
            "--render",
            "--controllers",
            "bench_helpers:Repulsive",
            "--scenarios",
            "pair",
            "--seed",
            "3",
            "--env",
            "max_cycles=200",
            "--speed",
            "8",
            "--video",
            str(path),
        ]
    )
    assert status == 0
    assert path.stat().st_size > 1000


def test_importing_the_benchmark_stays_light():
    code = (
        "import sys, formation_env.bench, formation_env.bench.cli; "
        "heavy = ('matplotlib', 'tqdm', 'ray', 'torch', 'baselines', 'agents'); "
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert done.stdout.strip() == "[]"


def test_installed_baselines_run_when_present(tmp_path):
    names = [
        n
        for n in ("vector_field", "khatib")
        if n in metadata.entry_points(group="formation_env.controllers").names
    ]
    try:
        for name in names:
            resolve(name, load=False)
    except Exception as error:  # noqa: BLE001
        pytest.skip(f"baselines not installed: {error}")
    if not names:
        pytest.skip("no baselines registered")
    config = BenchConfig(
        controllers=tuple(ControllerSpec(n, n) for n in names),
        scenarios=("pair",),
        episodes=2,
        batch_size=2,
        env=SHORT,
    )
    result = run(config, tmp_path)
    assert all(
        r["status"] == "ok" and r["episodes"] == 2 for r in result.summary["rows"]
    )


def test_a_crashing_worker_process_does_not_sink_the_run(tmp_path):
    config = small_config(
        controllers=(P, ControllerSpec("crash", "bench_helpers:Crashing")),
        scenarios=("triangle",),
    )
    result = run(config, tmp_path, workers=2)
    rows = {r["controller"]: r for r in result.summary["rows"]}
    assert rows["p"]["status"] == "ok" and rows["p"]["episodes"] == 6
    assert rows["crash"]["status"] == "failed"
    assert "worker process died (exit code 3)" in rows["crash"]["error"]
    clean = run(small_config(controllers=(P,), scenarios=("triangle",)), tmp_path / "b")
    # The crash cost the other controller nothing: its row is as in a clean run.
    assert (
        without_timing(clean.summary)["rows"][0]
        == without_timing(result.summary)["rows"][0]
    )
