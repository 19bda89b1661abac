"""ONNX policies: formation-export, and OnnxController on the real onnxruntime.

Every shipped model is exported once (module fixture); onnxruntime's actions must agree
with the torch controller's to 1e-5 on real env observations of the model's scenarios.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxscript")

import formation_env  # noqa: E402
from agents.controller import LearnedController, ModelLoadError  # noqa: E402
from agents.export import export_onnx, main  # noqa: E402
from agents.onnx_policy import (  # noqa: E402
    INPUT_NAME,
    METADATA_KEYS,
    OUTPUT_NAME,
    OnnxController,
    OnnxLoadError,
    onnx_combinator,
    read_onnx,
)
from agents.presets import PRETRAINED_DIR  # noqa: E402
from formation_env.policy import load_controller  # noqa: E402

SHIPPED = sorted(p.stem for p in PRETRAINED_DIR.glob("*.zip"))
ROWS = 1000
# Both runtimes compute in float32 and sum in different orders: most rows agree to
# 1e-7, but where the network is ill-conditioned (a few rows of swap and crowd30)
# they differ by up to ~3e-5, as much as torch in float32 differs from the same
# network in float64 there. So: 1e-5 on 99 % of the rows, 1e-4 on every row.
TOLERANCE = 1e-5
FLOOR = 1e-4
# A general model covers the whole suite: a few scenarios of different team sizes,
# with and without obstacles.
GENERAL_SCENARIOS = ("triangle", "swap", "crowd30", "obstacle_field")


# One plain full-layout model and the residual k-nearest one by default; every other
# shipped model in the slow run (each export takes tens of seconds on two cores).
FAST = ("pair_ppo", "mix_residual_ppo")


class _Exports(dict):
    """Shipped models exported on first use, once per test module."""

    def __init__(self, folder):
        super().__init__()
        self.folder = folder

    def __missing__(self, name):
        path = export_onnx(PRETRAINED_DIR / f"{name}.zip", self.folder / f"{name}.onnx")
        self[name] = path
        return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return _Exports(tmp_path_factory.mktemp("onnx"))


def _scenarios(name):
    meta = json.loads((PRETRAINED_DIR / f"{name}.json").read_text())
    return GENERAL_SCENARIOS if meta.get("observation") else (meta["scenario"],)


def _observation_batches(name):
    """Real observations: resets and steps of the model's scenarios under its own
    torch controller, until ``ROWS`` robot observations are collected."""
    scenarios = _scenarios(name)
    per_scenario = -(-ROWS // len(scenarios))
    for scenario in scenarios:
        env = formation_env.vector_env(8, scenario=scenario)
        torch_controller = LearnedController(env, PRETRAINED_DIR / f"{name}.zip")
        obs, _ = env.reset(seed=3)
        rows = 0
        while rows < per_scenario:
            yield env, torch_controller, obs
            rows += obs.shape[0] * obs.shape[1]
            for _ in range(25):  # spread the samples over the episode
                obs, *_ = env.step(torch_controller.act_batch(obs))


def test_the_shipped_models_are_found():
    assert {"mix_ppo", "mix_residual_ppo", "triangle_ppo"} <= set(SHIPPED)


@pytest.mark.parametrize(
    "name",
    [n if n in FAST else pytest.param(n, marks=pytest.mark.slow) for n in SHIPPED],
)
def test_onnxruntime_acts_as_torch_on_real_observations(exported, name):
    import torch

    mean_gaps, action_gaps = [], []
    for env, torch_controller, obs in _observation_batches(name):
        onnx_controller = OnnxController(env, exported[name])
        policy_input, _ = torch_controller.policy_input(obs)
        flat = policy_input.reshape(-1, policy_input.shape[-1])
        with torch.no_grad():
            expected = torch_controller.model.policy._predict(
                torch.as_tensor(flat), deterministic=True
            ).numpy()
        (mean,) = onnx_controller.session.run([OUTPUT_NAME], {INPUT_NAME: flat})
        mean_gaps.append(np.abs(mean - expected).max(axis=-1))
        gap = onnx_controller.act_batch(obs) - torch_controller.act_batch(obs)
        action_gaps.append(np.abs(gap).max(axis=-1).ravel())
    for gaps in (np.concatenate(mean_gaps), np.concatenate(action_gaps)):
        assert gaps.size >= ROWS
        assert np.mean(gaps <= TOLERANCE) >= 0.99, np.sort(gaps)[-20:]
        assert gaps.max() <= FLOOR


def test_the_metadata_describes_the_policy(exported):
    session, meta = read_onnx(exported["mix_residual_ppo"])
    source = json.loads((PRETRAINED_DIR / "mix_residual_ppo.json").read_text())
    assert set(session.get_modelmeta().custom_metadata_map) == set(METADATA_KEYS)
    assert meta["source_sha256"] == source["sha256"]
    assert meta["observation"] == {"kind": "k_nearest", "k": 6, "obstacles": 4}
    assert meta["base"] == "vector_field"
    assert meta["base_params"] == source["base_params"]
    assert meta["residual_scale"] == source["residual_scale"]
    assert meta["tasks"] == source["tasks"]
    assert meta["input_dim"] == source["obs_dim"] + 2
    assert meta["input_layout"]["base_action"] == [source["obs_dim"], meta["input_dim"]]
    assert (
        meta["input_layout"]["neighbour_valid"][1]
        - meta["input_layout"]["neighbour_valid"][0]
        == 6
    )
    _, plain = read_onnx(exported["pair_ppo"])  # a full-layout model
    pair = json.loads((PRETRAINED_DIR / "pair_ppo.json").read_text())
    assert plain["input_layout"] == pair["task"]["obs_layout"]


def test_an_episode_matches_the_torch_controller(exported):
    from formation_env.rollout import rollout

    results = []
    for make in (
        lambda env: OnnxController(env, exported["mix_residual_ppo"]),
        lambda env: LearnedController(env, PRETRAINED_DIR / "mix_residual_ppo.zip"),
    ):
        env = formation_env.vector_env(2, autoreset=False, scenario="triangle")
        results.append(rollout(make(env), env, seed=11))
    for onnx_episode, torch_episode in zip(*results, strict=True):
        assert onnx_episode.metrics["success"] == torch_episode.metrics["success"]
        assert onnx_episode.metrics["collision"] == torch_episode.metrics["collision"]
        assert np.isclose(
            onnx_episode.metrics["final_error_m"],
            torch_episode.metrics["final_error_m"],
            rtol=1e-3,
            atol=1e-6,
        )


def test_the_benchmark_runs_onnx_controllers(exported, tmp_path, monkeypatch):
    from formation_env.bench.cli import main as bench

    monkeypatch.chdir(tmp_path)
    target = f"onnx:{exported['pair_ppo']}"
    code = bench(
        ["--controllers", target, "--scenarios", "pair", "--episodes", "2"]
        + ["--out", str(tmp_path / "out"), "--workers", "1"]
        + ["--no-plots", "--no-progress"]
    )
    assert code in (0, None)
    rows = json.loads((tmp_path / "out" / "summary.json").read_text())["rows"]
    assert [(r["scenario"], r["episodes"]) for r in rows] == [("pair", 2)]
    assert 0.0 <= rows[0]["success_rate"] <= 1.0


def test_load_controller_builds_onnx_paths(exported):
    env = formation_env.vector_env(2, scenario="pair")
    controller = load_controller(f"onnx:{exported['pair_ppo']}", env)
    assert isinstance(controller, OnnxController)
    assert controller.params["runtime"] == "onnxruntime"
    obs, _ = env.reset(seed=0)
    assert controller.act_batch(obs).shape == (2, 2, 2)


def test_running_a_policy_imports_neither_torch_nor_sb3(exported):
    files = [
        (str(exported["mix_residual_ppo"]), "crowd10"),
        (str(exported["pair_ppo"]), "pair"),
    ]
    code = textwrap.dedent(
        f"""
        import sys
        import formation_env
        from agents.onnx_policy import OnnxController
        import agents.residual
        assert "torch" not in sys.modules and "stable_baselines3" not in sys.modules
        for path, scenario in {files!r}:
            env = formation_env.vector_env(2, scenario=scenario)
            obs, _ = env.reset(seed=0)
            actions = OnnxController(env, path).act_batch(obs)
            assert actions.shape == (2, env.task.n_agents, 2)
        heavy = [m for m in ("torch", "stable_baselines3", "onnx") if m in sys.modules]
        assert not heavy, heavy
        print("ok")
        """
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == "ok"


def _with_metadata(source, target, **changes):
    """A copy of an exported file with some metadata values replaced (JSON)."""
    model = onnx.load(str(source))
    for prop in model.metadata_props:
        if prop.key in changes:
            prop.value = json.dumps(changes[prop.key])
    onnx.save(model, str(target))
    return target


def test_a_missing_file_is_refused(tmp_path):
    env = formation_env.vector_env(1, scenario="pair")
    with pytest.raises(OnnxLoadError, match="no ONNX policy file"):
        OnnxController(env, tmp_path / "nothing.onnx")
    with pytest.raises(OnnxLoadError, match="names no file"):
        onnx_combinator(env)
    with pytest.raises(ValueError, match="names nothing after the colon"):
        load_controller("onnx:", env)


def test_a_file_that_is_not_onnx_is_refused(tmp_path):
    env = formation_env.vector_env(1, scenario="pair")
    bad = tmp_path / "model.onnx"
    bad.write_bytes((PRETRAINED_DIR / "pair_ppo.zip").read_bytes()[:4096])
    with pytest.raises(OnnxLoadError, match="not ONNX"):
        OnnxController(env, bad)
    assert issubclass(OnnxLoadError, ModelLoadError)


def test_onnx_without_our_metadata_is_refused(exported, tmp_path):
    model = onnx.load(str(exported["pair_ppo"]))
    del model.metadata_props[:]
    onnx.save(model, str(tmp_path / "bare.onnx"))
    env = formation_env.vector_env(1, scenario="pair")
    with pytest.raises(OnnxLoadError, match="not a formation-export policy"):
        OnnxController(env, tmp_path / "bare.onnx")


def test_a_base_named_module_attr_is_refused_without_importing(
    exported, tmp_path, monkeypatch
):
    canary = tmp_path / "onnx_canary_module.py"
    canary.write_text(f"open({str(tmp_path / 'imported')!r}, 'w').close()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    bad = _with_metadata(
        exported["mix_residual_ppo"],
        tmp_path / "evil.onnx",
        base="onnx_canary_module:factory",
    )
    env = formation_env.vector_env(1, scenario="triangle")
    with pytest.raises(OnnxLoadError, match="onnx_canary_module"):
        OnnxController(env, bad)
    assert "onnx_canary_module" not in sys.modules
    assert not (tmp_path / "imported").exists()


def test_a_policy_for_another_task_is_refused(exported, tmp_path):
    with pytest.raises(OnnxLoadError, match="trained for 2 robots"):
        OnnxController(
            formation_env.vector_env(1, scenario="triangle"), exported["pair_ppo"]
        )
    with pytest.raises(OnnxLoadError, match="u_max"):
        OnnxController(
            formation_env.vector_env(1, scenario="pair", u_max=0.2),
            exported["pair_ppo"],
        )
    with pytest.warns(RuntimeWarning, match="u_max"):
        OnnxController(
            formation_env.vector_env(1, scenario="pair", u_max=0.2),
            exported["pair_ppo"],
            check_task=False,
        )
    stale = _with_metadata(
        exported["pair_ppo"], tmp_path / "stale.onnx", input_layout={"heading": [0, 12]}
    )
    with pytest.raises(OnnxLoadError, match="re-export"):
        OnnxController(formation_env.vector_env(1, scenario="pair"), stale)


def test_a_wrong_format_or_non_json_metadata_is_refused(exported, tmp_path):
    env = formation_env.vector_env(1, scenario="pair")
    future = _with_metadata(exported["pair_ppo"], tmp_path / "f.onnx", onnx_format=99)
    with pytest.raises(OnnxLoadError, match="onnx_format 99"):
        OnnxController(env, future)
    model = onnx.load(str(exported["pair_ppo"]))
    model.metadata_props[1].value = "{not json"
    onnx.save(model, str(tmp_path / "j.onnx"))
    with pytest.raises(OnnxLoadError, match="not JSON"):
        OnnxController(env, tmp_path / "j.onnx")


def test_the_export_command_refuses_bad_input_and_changes_nothing(
    exported, tmp_path, capsys
):
    existing = tmp_path / "kept.onnx"
    existing.write_bytes(b"mine")
    assert main(["pair_ppo", "--out", str(existing)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert existing.read_bytes() == b"mine"
    assert main(["pair_ppo", "--out", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.txt").exists()
    with pytest.raises(SystemExit, match="no shipped model"):
        main(["no_such_model"])
    with pytest.raises(ModelLoadError, match="no model file"):
        export_onnx(tmp_path / "missing.zip", tmp_path / "m.onnx")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.onnx"]
