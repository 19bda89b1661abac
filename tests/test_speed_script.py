"""The speed script runs: each section once at tiny sizes (no timing is checked).

``benchmarks/speed.py`` measures speed against optional peers (mpe2, vmas,
navground); these tests only keep it from rotting. A missing peer is skipped, and
speed targets are never asserted.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
from importlib import metadata
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "speed.py"
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _installed(dist: str) -> bool:
    try:
        metadata.version(dist)
    except metadata.PackageNotFoundError:
        return False
    return True


@pytest.fixture(scope="module")
def speed():
    """The script as a module; the thread variables it sets are restored after."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    spec = importlib.util.spec_from_file_location("speed_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _positive(value) -> bool:
    return value is not None and value > 0


def test_mpe_newest_spread_module(speed):
    if not _installed("mpe2"):
        pytest.skip("mpe2 is not installed")
    module = speed.mpe_spread_module()
    assert re.fullmatch(r"mpe2\.simple_spread_v\d+", module.__name__)


def test_parallel_section(speed):
    mpe = _installed("mpe2")
    rows = speed.section_parallel([2], rounds=1, seconds=0.0, mpe=mpe)
    assert [r["n_agents"] for r in rows] == [2]
    assert _positive(rows[0]["formation_env"])
    assert _positive(rows[0]["mpe2"]) if mpe else rows[0]["mpe2"] is None


def test_vector_section(speed):
    vmas = _installed("vmas")
    rows = speed.section_vector([2], [2], rounds=1, seconds=0.0, vmas=vmas)
    assert _positive(rows[0]["formation_env"])
    assert _positive(rows[0]["vmas"]) if vmas else rows[0]["vmas"] is None
    skipped = speed.section_vector([2], [2], 1, 0.0, vmas=False, max_gb=0.0)
    assert skipped[0]["formation_env"] is None and skipped[0]["note"]


def test_threads_section(speed):
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    rows = speed.section_threads(4, [2], rounds=1, seconds=0.0, threads=2)
    assert _positive(rows[0]["threads_1"]) and _positive(rows[0]["threads_2"])


def test_loop_section(speed):
    pytest.importorskip("baselines.presets")
    navground = _installed("navground")
    rows = speed.section_loop(
        ["triangle"], [2], rounds=1, seconds=0.0, work=0, navground=navground
    )
    row = rows[0]
    assert row["n_agents"] == 3 and row["best_batch"] == 2
    assert _positive(row["loop"])
    assert _positive(row["bench"])  # formation-bench's own figure
    assert _positive(row["navground"]) if navground else row["navground"] is None


def test_navground_world_steps(speed):
    if not _installed("navground"):
        pytest.skip("navground is not installed")
    world = speed.navground_world(3)
    world.run(5, speed.DT)
    assert len(world.agents) == 3 and world.step == 5


def test_train_section(speed, tmp_path):
    pytest.importorskip("stable_baselines3")
    tiny = ("--num-teams=2", "--n-steps=16", "--batch-size=32", "--n-epochs=1")
    train = speed.section_train(96, workdir=str(tmp_path), extra=tiny)
    assert train["timesteps"] >= 96 and train["n_agents"] == 3
    assert train["learn_s"] >= 0.0


def test_compile_section(speed):
    comp = speed.section_compile(warm_runs=1)
    for key in ("cold", "warm"):
        assert comp[key]["total_s"] > 0.0
    assert comp["cache_kb"] > 0.0


def test_controllers_section_in_default_settings(speed):
    pytest.importorskip("baselines.presets")
    learned = _installed("stable-baselines3")
    names = ["vector_field", "khatib"] + (["ppo"] if learned else [])
    cost = speed.section_controllers(names, "triangle", 2, rounds=1, steps=2)
    rows = {r["controller"]: r for r in cost["rows"]}
    assert list(rows) == names
    assert rows["vector_field"]["cost"] == pytest.approx(1.0)
    for r in rows.values():
        assert _positive(r["batch_steps_per_s"]) and _positive(r["cost"])
        assert r["note"] is None
    # The busy process beside the probe is ended afterwards.
    with pytest.raises(ProcessLookupError):
        os.kill(cost["busy_pid"], 0)
    text = speed._md_controllers(cost)
    assert any("(g) Controllers in default settings" in line for line in text)
    missing = speed.section_controllers(
        ["vector_field", "no_such_law"], "triangle", 2, 1, 2, busy=False
    )
    assert missing["rows"][1]["cost"] is None and missing["rows"][1]["note"]


def test_markdown_and_json(speed, tmp_path, capsys):
    args = speed._parser().parse_args(["--quick", "--no-vmas-collide"])
    assert args.quick and not args.vmas_collide
    rows = speed.section_loop(["triangle"], [2], 1, 0.0, work=0, navground=False)
    result = {
        "machine": speed.machine_info(),
        "settings": {
            "command": "python benchmarks/speed.py --quick",
            "rounds": 1,
            "seconds": 0.0,
            "wall_s": 1.0,
            "vmas_collide": True,
            "load_before": speed.load(),
            "load_after": speed.load(),
        },
        "parallel": speed.section_parallel([2], 1, 0.0, mpe=False),
        "vector": speed.section_vector([2], [2], 1, 0.0, vmas=False),
        "loop": rows,
    }
    text = speed.markdown(result)
    assert "(a) ParallelEnv" in text and "(b) `vector_env`" in text
    assert "(d) The benchmark loop" in text
    for peer in ("numba", "numpy"):
        assert result["machine"][peer]
    path = tmp_path / "speed.json"
    path.write_text(json.dumps(result, default=str))
    assert json.loads(path.read_text())["machine"]["cores"] >= 1


def test_step_breakdown_sorts_a_step_into_its_parts(speed):
    import speed_profile  # the script put its folder on sys.path

    row = speed_profile.step_breakdown(4, 3, steps=5)
    assert set(row) == {"step_us", *speed_profile.PARTS}
    assert all(v >= 0 for v in row.values())
    # The compiled kernels ran in every step; the interpreted parts fill the rest.
    assert row["dynamics"] > 0 and row["task"] > 0
    interpreted = row["infos"] + row["python"]
    compiled = row["dynamics"] + row["finite"] + row["task"]
    if interpreted > 0:
        assert abs(compiled + interpreted - row["step_us"]) < 1e-6 * row["step_us"]
    with pytest.raises(ValueError, match="steps must be at least 1"):
        speed_profile.step_breakdown(4, 3, steps=0)


def test_breakdown_categories(speed):
    import speed_profile

    root = "/x/formation_env/"
    assert (
        speed_profile.classify(root + "dynamics/unicycle.py", "advance") == "dynamics"
    )
    assert speed_profile.classify(root + "kernel.py", "first_nonfinite") == "finite"
    assert speed_profile.classify(root + "kernel.py", "task_serial") == "task"
    assert speed_profile.classify(root + "schema.py", "team_arrays") == "infos"
    assert speed_profile.classify(root + "core.py", "step") == "python"
    assert speed_profile.classify("~", "<method 'astype'>") == "python"


def test_vector_rows_carry_the_breakdown_table(speed):
    rows = speed.section_vector([2], [2], rounds=1, seconds=0.0, vmas=False)
    assert rows[0]["breakdown"]["step_us"] > 0
    text = "\n".join(speed._md_breakdown(rows))
    assert "where a `vector_env` step's time goes" in text
    assert "| 2 | 2 |" in text
