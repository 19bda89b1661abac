"""marl_eval.json and the rliable aggregate across scenarios (formation_env.bench.report).

One small benchmark run (two controllers, two scenarios, 8 episodes) is written once
through the real CLI; the tests read its files and check them against independent
computations with numpy and scipy, and against rliable and marl-eval themselves.
"""

import json
import math
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy import stats

from formation_env.bench import report
from formation_env.bench.layout import ResultsLayout

rliable_metrics = pytest.importorskip("rliable.metrics")
rly = pytest.importorskip("rliable.library")

CONTROLLERS = ("vector_field", "khatib")
SCENARIOS = ("pair", "triangle")
EPISODES = 8


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from formation_env.bench.cli import main

    out = tmp_path_factory.mktemp("report") / "r"
    argv = ["--controllers", *CONTROLLERS, "--scenarios", *SCENARIOS]
    argv += ["--episodes", str(EPISODES), "--out", str(out), "--workers", "1"]
    assert main([*argv, "--no-progress"]) == 0
    return out


def _load(path):
    return json.loads(path.read_text(encoding="utf-8"))


def _records(out):
    lines = (out / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def _success_matrix(out, controller):
    """(blocks, scenarios) success rates straight from episodes.jsonl."""
    records = [r for r in _records(out) if r["controller"] == controller]
    columns = []
    for scenario in SCENARIOS:
        by_episode = sorted(
            (r["episode"], float(r["success"]))
            for r in records
            if r["scenario"] == scenario
        )
        values = np.array([v for _, v in by_episode])
        assert values.size == EPISODES
        columns.append(values.reshape(2, EPISODES // 2).mean(axis=1))
    return np.stack(columns, axis=1)


def test_marl_eval_json_has_marl_evals_layout(run):
    data = _load(run / "marl_eval.json")
    assert list(data) == ["formation_env"]
    tasks = data["formation_env"]
    assert list(tasks) == list(SCENARIOS)
    records = _records(run)
    for scenario in SCENARIOS:
        assert list(tasks[scenario]) == list(CONTROLLERS)
        for controller in CONTROLLERS:
            runs = tasks[scenario][controller]
            assert list(runs) == ["seed_0", "seed_1"]
            expected = [
                int(r["success"])
                for r in sorted(records, key=lambda r: r["episode"])
                if (r["controller"], r["scenario"]) == (controller, scenario)
            ]
            got = []
            for name in runs:
                assert set(runs[name]) == {"step_0", "absolute_metrics"}
                step, final = runs[name]["step_0"], runs[name]["absolute_metrics"]
                assert step["step_count"] == 0
                assert {k: v for k, v in step.items() if k != "step_count"} == final
                for key in ("success", "collision", "violation", "min_distance_ratio"):
                    assert key in final
                assert len(final["success"]) == EPISODES // 2
                got += final["success"]
            assert got == expected


def test_marl_eval_values_are_finite_numbers(run):
    data = _load(run / "marl_eval.json")

    def walk(node):
        if isinstance(node, dict):
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                assert isinstance(value, (int, float)) and not isinstance(value, bool)
                assert math.isfinite(value)
        else:
            assert isinstance(node, int)  # step_count

    walk(data)
    # No obstacle in these scenarios: the clearance is not finite, so its lists are
    # empty rather than holding nulls.
    final = data["formation_env"]["pair"]["khatib"]["seed_0"]["absolute_metrics"]
    assert final["obstacle_clearance_ratio"] == []


def test_iqm_and_mean_match_an_independent_computation(run):
    aggregate = _load(run / "aggregate.json")
    assert aggregate["tasks"] == list(SCENARIOS)
    assert aggregate["controllers"] == list(CONTROLLERS)
    assert aggregate["runs"] == 2
    assert aggregate["blocks"] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    for controller in CONTROLLERS:
        matrix = _success_matrix(run, controller)
        iqm = aggregate["iqm"][controller]
        assert iqm["estimate"] == pytest.approx(
            stats.trim_mean(matrix, 0.25, axis=None), abs=1e-12
        )
        mean = aggregate["mean"][controller]
        assert mean["estimate"] == pytest.approx(matrix.mean(), abs=1e-12)
        for value in (iqm, mean):
            low, high = value["ci95"]
            assert 0.0 <= low <= high <= 1.0
            assert low - 1e-12 <= value["estimate"] <= high + 1e-12


def test_probability_of_improvement_matches_rliable(run):
    aggregate = _load(run / "aggregate.json")
    (pair,) = aggregate["probability_of_improvement"]
    assert (pair["x"], pair["y"]) == CONTROLLERS
    x, y = (_success_matrix(run, c) for c in CONTROLLERS)
    expected = rliable_metrics.probability_of_improvement(x, y)
    assert pair["estimate"] == pytest.approx(expected, abs=1e-12)
    low, high = pair["ci95"]
    assert 0.0 <= low <= high <= 1.0


def test_fast_probability_of_improvement_is_rliables():
    rng = np.random.default_rng(7)
    for _ in range(200):
        runs_x, runs_y, tasks = rng.integers(1, 7, size=3)
        x = rng.integers(0, 5, size=(runs_x, tasks)) / 4
        y = x.copy() if rng.random() < 0.2 else rng.integers(0, 5, (runs_y, tasks)) / 4
        assert report.probability_of_improvement(x, y) == pytest.approx(
            rliable_metrics.probability_of_improvement(x, y), abs=1e-12
        )


def test_a_controller_against_itself_is_one_half():
    scores = np.random.default_rng(3).integers(0, 5, size=(6, 4)) / 4
    point, interval = rly.get_interval_estimates(
        {"self": (scores, scores)}, report.probability_of_improvement, reps=200
    )
    assert point["self"] == 0.5
    assert rliable_metrics.probability_of_improvement(scores, scores) == 0.5
    result = report.aggregate_scores({"a": scores, "b": scores.copy()}, reps=200)
    (pair,) = result["probability_of_improvement"]
    assert pair["estimate"] == 0.5


def test_the_performance_profile_is_written(run):
    path = run / "plots" / "performance_profile.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    profile = _load(run / "aggregate.json")["performance_profile"]
    assert profile["tau"] == list(report.PROFILE_TAUS)
    for controller in CONTROLLERS:
        matrix = _success_matrix(run, controller)
        expected = [float(np.mean(matrix > tau)) for tau in report.PROFILE_TAUS]
        assert profile["profiles"][controller] == pytest.approx(expected)
    assert path in ResultsLayout(run).result_files()
    for name in ("marl_eval.json", "aggregate.json", "aggregate.md"):
        assert run / name in ResultsLayout(run).result_files()


def test_same_inputs_give_identical_files(run):
    names = ("marl_eval.json", "aggregate.json", "aggregate.md")
    before = {name: (run / name).read_bytes() for name in names}
    state = np.random.get_state()
    np.random.seed(12345)
    expected_draw = np.random.random()
    np.random.seed(12345)
    report.report_folder(run)
    # The global generator that rliable draws from is handed back untouched.
    assert np.random.random() == expected_draw
    np.random.set_state(state)
    assert {name: (run / name).read_bytes() for name in names} == before


def test_aggregate_markdown_lists_every_controller(run):
    text = (run / "aggregate.md").read_text(encoding="utf-8")
    assert "IQM success [%]" in text and "P(X > Y)" in text
    aggregate = _load(run / "aggregate.json")
    for controller in CONTROLLERS:
        iqm = aggregate["iqm"][controller]["estimate"]
        assert f"| {controller} | {100 * iqm:.1f} |" in text


def test_marl_evals_own_loader_reads_the_file(run):
    utils = pytest.importorskip("marl_eval.utils.data_processing_utils")
    raw = _load(run / "marl_eval.json")
    processed = utils.data_process_pipeline(raw_data=raw, metrics_to_normalize=[])
    assert processed["extra"]["number_of_runs"] == 2
    matrices, _ = utils.create_matrices_for_rliable(processed, "formation_env", [])
    ours, _ = report.score_matrices(raw)
    for controller in CONTROLLERS:
        np.testing.assert_allclose(
            matrices["mean_success"][controller], ours[controller]
        )


def test_without_rliable_the_marl_eval_file_stays_and_the_extra_is_named(run, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(run, folder)
    script = textwrap.dedent(
        f"""
        import sys, warnings
        sys.modules["rliable"] = None  # as if the report extra were not installed
        from formation_env.bench.report import report_folder
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert report_folder({str(folder)!r}) == []
        print([str(w.message) for w in caught])
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "formation-env[report]" in result.stdout
    assert (folder / "marl_eval.json").read_bytes() == (
        run / "marl_eval.json"
    ).read_bytes()
    for stale in ("aggregate.json", "aggregate.md", "plots/performance_profile.png"):
        assert not (folder / stale).exists()


def test_seed_blocks_are_consecutive_and_cover_every_episode():
    assert report.seed_blocks(32) == [list(range(4 * k, 4 * k + 4)) for k in range(8)]
    assert report.seed_blocks(10) == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    assert report.seed_blocks(3) == [[0, 1, 2]]
    assert report.seed_blocks(1) == [[0]]
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
            report.seed_blocks(bad)
    with pytest.raises(ValueError, match="per_block must be an integer >= 1, got 0"):
        report.seed_blocks(8, 0)


def _row(controller, scenario, episodes, status="ok"):
    return {
        "controller": controller,
        "scenario": scenario,
        "episodes": episodes,
        "status": status,
    }


def _record(controller, scenario, episode, success):
    return {
        "controller": controller,
        "scenario": scenario,
        "episode": episode,
        "seed": episode,
        "success": success,
        "time_to_formation_s": 1.5 if success else None,
    }


def test_a_fixed_start_fills_every_block_and_failed_rows_are_left_out():
    summary = {
        "rows": [
            _row("a", "paper_exp2", 1),
            _row("a", "pair", 8),
            _row("b", "paper_exp2", 1, status="failed"),
            _row("b", "pair", 8),
        ]
    }
    records = [_record("a", "paper_exp2", 0, True)]
    records += [_record(c, "pair", e, e % 2 == 0) for c in "ab" for e in range(8)]
    # Episodes of an earlier, longer run in the same folder are not this run's.
    records += [_record("a", "pair", e, True) for e in range(8, 12)]
    data = report.marl_eval_results(summary, records)["formation_env"]
    assert list(data["paper_exp2"]) == ["a"]
    fixed = data["paper_exp2"]["a"]
    assert list(fixed) == ["seed_0", "seed_1"]
    for block in fixed.values():
        assert block["absolute_metrics"]["success"] == [1]
    pair = data["pair"]["b"]["seed_1"]["absolute_metrics"]
    assert pair["success"] == [1, 0, 1, 0]
    assert pair["time_to_formation_s"] == [1.5, 1.5]  # the failures' nulls left out
    scores, tasks = report.score_matrices({"formation_env": data})
    assert tasks == ["pair"]  # the only scenario both controllers finished
    np.testing.assert_array_equal(scores["a"], [[0.5], [0.5]])


def test_score_matrices_read_benchmarl_style_runs_without_absolute_metrics():
    def benchmarl_run(*returns):
        return {
            f"step_{i}": {"step_count": 1000 * i, "return": [r]}
            for i, r in enumerate(returns)
        }

    data = {
        "formation_env": {
            "triangle": {
                "mappo": {
                    "seed_0": benchmarl_run(1.0, 3.0),
                    "seed_1": benchmarl_run(2.0, 5.0),
                }
            },
            "pair": {
                "mappo": {
                    "seed_0": benchmarl_run(0.0, 4.0),
                    "seed_1": benchmarl_run(1.0, 6.0),
                }
            },
        }
    }
    scores, tasks = report.score_matrices(data, "return")
    assert tasks == ["triangle", "pair"]
    np.testing.assert_array_equal(scores["mappo"], [[3.0, 4.0], [5.0, 6.0]])
    with pytest.raises(KeyError, match="no environment 'vmas'.*formation_env"):
        report.score_matrices(data, "return", env="vmas")
    with pytest.raises(ValueError, match="runs without 'success'"):
        report.score_matrices(data, "success")
    with pytest.raises(ValueError, match="no task of 'formation_env' has every"):
        report.score_matrices(data, "return", algorithms=["mappo", "ippo"])


def test_bad_scores_are_refused_naming_the_value():
    with pytest.raises(ValueError, match="reps must be an integer >= 1, got 0"):
        report.aggregate_scores({"a": np.ones((2, 2))}, reps=0)
    with pytest.raises(ValueError, match=r"same tasks.*'b': \(2, 3\)"):
        report.aggregate_scores({"a": np.ones((2, 2)), "b": np.ones((2, 3))})
    with pytest.raises(ValueError, match="no scores to aggregate"):
        report.aggregate_scores({})
