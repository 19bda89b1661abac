"""Learned agents: the SB3 VecEnv adapter, training, saving/loading, shipped models."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor  # noqa: E402

import formation_env  # noqa: E402
from agents.controller import LearnedController, ModelLoadError, load_model  # noqa: E402
from agents.presets import ppo, pretrained, residual_ppo  # noqa: E402
from agents.train import TrainConfig, main, make_config, train  # noqa: E402
from agents.vec_env import FormationVecEnv  # noqa: E402
from formation_env.policy import BatchController  # noqa: E402

torch.set_num_threads(1)


class StandInBase(BatchController):
    """A test-only proportional law read through the layout: ``clip(e / d)``."""

    name = "stand_in"

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        error = self.layout.get(observations, "formation_error")
        return np.clip(error / self.task.d, -1.0, 1.0).astype(np.float32)


TINY = dict(
    total_timesteps=512,
    num_teams=4,
    n_steps=32,
    batch_size=128,
    n_epochs=1,
    eval_every=256,
    eval_episodes=2,
    final_episodes=2,
    checkpoint_every=256,
    env_kwargs={"max_cycles": 40},
)
"""Settings of a training run of a few hundred robot-steps."""


def tiny_config(tmp_path, **overrides) -> TrainConfig:
    """A training run of a few hundred robot-steps."""
    kwargs = dict(TINY, progress_bar=False, tensorboard=False, out=str(tmp_path))
    kwargs.update(overrides)
    return make_config(
        kwargs.pop("scenario", "pair"), kwargs.pop("algo", "ppo"), **kwargs
    )


# --------------------------------------------------------------------------- VecEnv
@pytest.mark.parametrize("scenario", ["pair", "triangle"])
def test_vec_env_steps_the_same_trajectories_as_the_core(scenario):
    kwargs = {"scenario": scenario, "max_cycles": 30}
    adapter = FormationVecEnv(3, **kwargs)
    core = formation_env.vector_env(3, **kwargs)
    n = core.n_agents
    adapter.seed(11)
    obs_a = adapter.reset()
    obs_c, _ = core.reset(seed=11)
    np.testing.assert_array_equal(obs_a, obs_c.reshape(-1, core.obs_dim))
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(100):  # several episodes: autoresets included
        actions = rng.uniform(-1.2, 1.2, (3 * n, 2)).astype(np.float32)
        obs_a, rew_a, done_a, infos = adapter.step(actions)
        obs_c, rew_c, term, trunc, info_c = core.step(actions.reshape(3, n, 2))
        np.testing.assert_array_equal(obs_a, obs_c.reshape(-1, core.obs_dim))
        np.testing.assert_allclose(rew_a, rew_c.reshape(-1), rtol=1e-6)
        np.testing.assert_array_equal(done_a, (term | trunc).reshape(-1))
        assert len(infos) == 3 * n
        for k in np.flatnonzero(done_a):
            b, i = divmod(k, n)
            np.testing.assert_array_equal(
                infos[k]["terminal_observation"], info_c["final_obs"][b, i]
            )
            assert infos[k]["TimeLimit.truncated"] == bool(
                trunc[b, 0] and not term[b, 0]
            )
            assert infos[k]["episode"]["l"] == info_c["formation_episode"]["length"][b]
            finished += 1
    assert finished >= 3 * n * 3


def test_vec_env_passes_sb3_checks():
    env = FormationVecEnv(4, scenario="triangle", max_cycles=20)
    assert env.num_envs == 12
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert env.observation_space.dtype == np.float32
    assert env.seed(3) == [3, 3, 3, 4, 4, 4, 5, 5, 5, 6, 6, 6]
    wrapped = VecMonitor(VecCheckNan(env, raise_exception=True))
    obs = wrapped.reset()
    assert obs.shape == (12, env.observation_space.shape[0]) and obs.dtype == np.float32
    assert env.observation_space.contains(obs[0])
    episodes = 0
    for _ in range(45):
        obs, rewards, dones, infos = wrapped.step(np.zeros((12, 2), np.float32))
        assert rewards.shape == (12,) and dones.shape == (12,) and dones.dtype == bool
        episodes += sum("formation_episode" in info for info in infos)
    assert episodes == 2 * 4  # two episodes of four teams, counted once per team
    assert env.env_is_wrapped(gym.Wrapper) == [False] * 12
    assert env.get_attr("n_agents", [0, 1]) == [3, 3]
    assert env.env_method("seeds", indices=[0])[0][:1] == [3]
    model = PPO(
        "MlpPolicy", wrapped, n_steps=16, batch_size=48, n_epochs=1, device="cpu"
    )
    model.learn(64)
    mean, _ = evaluate_policy(model, wrapped, n_eval_episodes=2, warn=False)
    assert np.isfinite(mean)


def test_centralised_gym_env_checks_and_trains_with_make_vec_env():
    check_env(gym.make("formation_env/Pair-v0").unwrapped)
    venv = make_vec_env(
        "formation_env/Pair-v0", n_envs=2, env_kwargs={"max_cycles": 20}
    )
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, device="cpu")
    model.learn(64)


def test_residual_vec_env_adds_the_bounded_residual():
    task = formation_env.vector_env(1, scenario="triangle").task
    base = StandInBase(task)
    env = FormationVecEnv(
        2, base=base, residual_scale=0.3, scenario="triangle", max_cycles=25
    )
    core = formation_env.vector_env(2, scenario="triangle", max_cycles=25)
    env.seed(5)
    obs = env.reset()
    core_obs, _ = core.reset(seed=5)
    dim = core.obs_dim
    assert obs.shape == (6, dim + 2)
    rng = np.random.default_rng(1)
    for _ in range(60):
        base_actions = base.act_batch(core_obs)
        np.testing.assert_allclose(obs[:, dim:], base_actions.reshape(-1, 2), atol=1e-6)
        residual = rng.uniform(-2, 2, (6, 2)).astype(np.float32)
        expected = np.clip(
            base_actions + 0.3 * np.clip(residual, -1, 1).reshape(2, 3, 2), -1, 1
        )
        obs, rewards, dones, infos = env.step(residual)
        core_obs, core_rew, *_ = core.step(expected.astype(np.float32))
        np.testing.assert_allclose(obs[:, :dim], core_obs.reshape(-1, dim), atol=1e-6)
        for k in np.flatnonzero(dones):
            assert infos[k]["terminal_observation"].shape == (dim + 2,)


def test_residual_uses_the_vector_field_base():
    pytest.importorskip("baselines.presets")
    from agents.residual import make_base

    env = formation_env.vector_env(2, scenario="pair")
    obs, _ = env.reset(seed=0)
    base = make_base(env)
    np.testing.assert_array_equal(base.act_batch(obs), base.act_batch(obs))
    assert base.name == "vector_field"


# ---------------------------------------------------------------- train, save, load
def test_training_runs_and_the_model_round_trips(tmp_path):
    result = train(tiny_config(tmp_path))
    run = tmp_path / "pair__ppo__0"
    for name in (
        "model.zip",
        "model.json",
        "last_model.zip",
        "config.json",
        "evaluations.jsonl",
    ):
        assert (run / name).is_file(), name
    meta = json.loads((run / "model.json").read_text())
    assert meta["algo"] == "ppo" and meta["n_agents"] == 2
    for key in ("success_rate", "collision_rate", "violation_rate"):
        assert 0.0 <= meta["evaluation"][key] <= 1.0
        assert 0.0 <= meta["evaluation_vector_field"][key] <= 1.0
    assert 0.0 < meta["env_share"] < 1.0
    rows = [
        json.loads(line)
        for line in (run / "evaluations.jsonl").read_text().splitlines()
    ]
    assert [r["timesteps"] for r in rows][:2] == [256, 512]
    assert "vector_field" in rows[0]
    assert meta["command"].startswith("formation-train --scenario pair --algo ppo")

    env = formation_env.parallel_env(scenario="pair")
    controller = LearnedController(env, result.model_path)
    obs, _ = env.reset(seed=3)
    batch = np.stack([obs[a] for a in env.agents])[None]
    actions = controller.act_batch(batch)
    assert actions.shape == (1, 2, 2) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0)
    # The same weights loaded by SB3 give the same deterministic actions.
    model, _ = load_model(result.model_path)
    direct, _ = model.predict(batch[0], deterministic=True)
    np.testing.assert_allclose(actions[0], np.clip(direct, -1, 1), atol=1e-6)
    again = LearnedController(env, result.model_path).act(obs)
    for i, agent in enumerate(env.agents):
        np.testing.assert_array_equal(again[agent], actions[0, i])


def test_residual_training_runs(tmp_path):
    pytest.importorskip("baselines.presets")
    result = train(
        tiny_config(
            tmp_path, scenario="triangle", algo="residual_ppo", total_timesteps=384
        )
    )
    meta = result.metadata
    assert meta["algo"] == "residual_ppo" and meta["base"] == "vector_field"
    controller = residual_ppo(
        formation_env.vector_env(1, scenario="triangle"), model=result.model_path
    )
    obs, _ = formation_env.vector_env(3, scenario="triangle").reset(seed=0)
    np.testing.assert_array_equal(controller.act_batch(obs), controller.act_batch(obs))
    with pytest.raises(ModelLoadError, match="residual_ppo model, not ppo"):
        ppo(formation_env.vector_env(1, scenario="triangle"), model=result.model_path)


def _residual_over(tmp_path, **base):
    """A tiny residual run on the triangle over the given base, and its controller."""
    pytest.importorskip("baselines.presets")
    cfg = tiny_config(
        tmp_path, scenario="triangle", algo="residual_ppo", total_timesteps=256, **base
    )
    result = train(cfg)
    env = formation_env.vector_env(1, scenario="triangle")
    return result.metadata, residual_ppo(env, model=result.model_path)


def test_a_residual_run_trains_over_the_base_it_is_given(tmp_path):
    """--base-params reaches the training env, the evaluations and the model file."""
    meta, controller = _residual_over(tmp_path, base_params={"epsilon": 4.0})
    assert meta["base_params"]["epsilon"] == 4.0
    assert meta["train_config"]["base_params"] == {"epsilon": 4.0}
    assert controller.base.law_params.epsilon == 4.0
    with pytest.raises(ValueError, match="declares no parameter"):
        tiny_config(tmp_path, algo="residual_ppo", base_params={"epsilonn": 4.0})
    with pytest.raises(ValueError, match="residual_ppo only"):
        tiny_config(tmp_path, base_params={"epsilon": 4.0})


def test_a_residual_run_trains_over_another_base_by_name(tmp_path):
    """--base khatib: the model file names it, and acting rebuilds it with its gains."""
    gains = {"d": 0.24, "eta": 30000.0}
    meta, controller = _residual_over(tmp_path, base="khatib", base_params=gains)
    assert meta["base"] == meta["train_config"]["base"] == "khatib"
    assert meta["base_params"]["d"] == 0.24
    assert controller.base.name == "khatib"
    law = controller.base.law_params
    assert (law.d, law.eta) == (0.24, 30000.0)
    with pytest.raises(ValueError, match="unknown controller 'khatibb'"):
        tiny_config(tmp_path, algo="residual_ppo", base="khatibb")
    with pytest.raises(ValueError, match="declares no parameter"):
        tiny_config(
            tmp_path, algo="residual_ppo", base="khatib", base_params={"epsilon": 4.0}
        )
    with pytest.raises(ValueError, match="--base applies to residual_ppo only"):
        tiny_config(tmp_path, base="khatib")


def test_resume_continues_from_the_checkpoint(tmp_path):
    first = train(tiny_config(tmp_path, total_timesteps=256))
    assert first.model.num_timesteps == 256
    assert (tmp_path / "pair__ppo__0" / "checkpoints" / "ckpt_256.zip").is_file()
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_config(tmp_path, total_timesteps=768))
    resumed = train(tiny_config(tmp_path, total_timesteps=768, resume=True))
    # 256 from the checkpoint + 512 more (a restart from scratch: 768 - 256).
    assert resumed.model.num_timesteps == 768
    rows = (tmp_path / "pair__ppo__0" / "evaluations.jsonl").read_text().splitlines()
    assert [json.loads(r)["timesteps"] for r in rows] == [256, 512, 768]


def test_init_from_starts_from_a_models_weights(tmp_path):
    from agents.train import _load_init_weights, _sha256, build_model

    first = train(tiny_config(tmp_path, total_timesteps=256, run_name="first"))
    # The loader copies the policy weights into a fresh model.
    cfg = tiny_config(tmp_path, run_name="probe", seed=5)
    env = FormationVecEnv(cfg.num_teams, scenario="pair", **cfg.env_kwargs)
    fresh = build_model(cfg, env)
    _load_init_weights(fresh, first.model_path, cfg)
    saved, _ = load_model(first.model_path)
    for key, value in saved.policy.state_dict().items():
        torch.testing.assert_close(fresh.policy.state_dict()[key], value)
    # A run started from it records the file and its hash in the command/metadata.
    result = train(
        tiny_config(
            tmp_path,
            total_timesteps=256,
            run_name="tuned",
            init_from=str(first.model_path),
        )
    )
    meta = result.metadata
    assert f"--init-from {first.model_path}" in meta["command"]
    assert meta["init_from_sha256"] == _sha256(first.model_path)
    assert meta["train_config"]["init_from"] == str(first.model_path)
    with pytest.raises(FileNotFoundError, match="--init-from"):
        train(tiny_config(tmp_path, run_name="missing", init_from="nope.zip"))
    with pytest.raises(ValueError, match="not a triangle ppo model"):
        train(
            tiny_config(
                tmp_path,
                scenario="triangle",
                run_name="wrong",
                init_from=str(first.model_path),
            )
        )


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
def test_interrupt_writes_a_checkpoint_and_resume_finishes(
    tmp_path, monkeypatch, error, capsys
):
    """Ctrl-C or a crash (here in the env) keeps the weights; --resume finishes."""
    calls = {"n": 0}
    original = FormationVecEnv.step_wait

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 100:
            raise error("boom")
        return original(self)

    monkeypatch.setattr(FormationVecEnv, "step_wait", flaky)
    with pytest.raises(error):
        train(tiny_config(tmp_path, total_timesteps=1024, checkpoint_every=10_000))
    assert "continue with --resume" in capsys.readouterr().err
    ckpts = list((tmp_path / "pair__ppo__0" / "checkpoints").glob("ckpt_*.zip"))
    assert len(ckpts) == 1
    monkeypatch.setattr(FormationVecEnv, "step_wait", original)
    result = train(tiny_config(tmp_path, total_timesteps=1024, resume=True))
    assert result.model.num_timesteps >= 1024


def test_cli_trains_and_exports(tmp_path, capsys):
    code = main(
        [
            "--scenario",
            "pair",
            "--total-timesteps",
            "256",
            "--num-teams",
            "4",
            "--n-steps",
            "32",
            "--batch-size",
            "128",
            "--n-epochs",
            "1",
            "--eval-every",
            "0",
            "--eval-episodes",
            "2",
            "--final-episodes",
            "2",
            "--no-progress-bar",
            "--no-tensorboard",
            "--env-kwargs",
            '{"max_cycles": 40}',
            "--out",
            str(tmp_path),
            "--export",
            str(tmp_path / "shipped"),
        ]
    )
    assert code == 0
    assert "pair ppo: success" in capsys.readouterr().out
    assert (tmp_path / "shipped" / "pair_ppo.zip").is_file()
    assert (tmp_path / "shipped" / "pair_ppo.json").is_file()
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert main(["--algo", "dqn"]) == 2


def test_the_summary_line_counts_a_dagger_fit_apart_from_ppo():
    from agents.train_cli import _dagger_time

    assert _dagger_time({"distill": {"rounds": [], "wall_time_s": 725.4}}) == (
        ", after a DAgger fit of 725 s"
    )
    assert _dagger_time({}) == "" and _dagger_time({"distill": None}) == ""


def test_presets_merge_overrides():
    cfg = make_config("triangle", "residual_ppo", env_kwargs={"max_cycles": 10}, seed=3)
    assert cfg.env_kwargs["max_cycles"] == 10 and cfg.env_kwargs["dt"] == 0.05
    assert cfg.seed == 3
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        make_config("pair", "ppo", learning_rat=1.0)
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="sac")


# ------------------------------------------------------------------ errors on loading
def test_missing_and_corrupt_model_files_get_clear_errors(tmp_path):
    task = formation_env.vector_env(1, scenario="pair").task
    missing = tmp_path / "nothing.zip"
    with pytest.raises(
        ModelLoadError, match="no model file at .*nothing.zip.*formation-train"
    ):
        LearnedController(task, missing)
    corrupt = tmp_path / "broken.zip"
    corrupt.write_bytes(b"this is not a zip file")
    with pytest.raises(ModelLoadError, match="no metadata file"):
        LearnedController(task, corrupt)
    corrupt.with_suffix(".json").write_text(
        json.dumps({"algo": "ppo", "n_agents": 2, "obs_dim": 12})
    )
    with pytest.raises(ModelLoadError, match="cannot load model .*broken.zip.*corrupt"):
        LearnedController(task, corrupt)
    corrupt.with_suffix(".json").write_text("{not json")
    with pytest.raises(
        ModelLoadError, match="cannot read model metadata .*broken.json"
    ):
        LearnedController(task, corrupt)
    from agents.presets import pretrained_path

    with pytest.raises(
        ModelLoadError, match="no pretrained ppo model for scenario 'my_task'"
    ):
        pretrained_path("my_task", "ppo")


# ------------------------------------------------------------------- shipped models
SHIPPED = [
    ("pair", "ppo"),
    ("triangle", "ppo"),
    ("triangle", "residual_ppo"),
    ("corridor", "ppo"),
    ("hexagon", "residual_ppo"),
    ("crowd10", "residual_ppo"),
    ("crowd30", "residual_ppo"),
]


def test_the_required_models_are_shipped():
    assert set(SHIPPED) <= set(pretrained())


@pytest.mark.parametrize(("scenario", "algo"), SHIPPED)
def test_shipped_models_load_and_act_deterministically(scenario, algo):
    factory = {"ppo": ppo, "residual_ppo": residual_ppo}[algo]
    env = formation_env.parallel_env(scenario=scenario)
    controller = factory(env)
    meta = controller.metadata
    assert controller.name == algo
    # A scenario's own k-nearest model is a mix run over that scenario alone.
    assert meta["scenario"] == scenario or meta["scenarios"] == [scenario], meta
    obs, _ = env.reset(seed=0)
    first = controller.act(obs)
    assert set(first) == set(env.agents)
    for _ in range(20):
        actions = controller.act(obs)
        obs, *_ = env.step(actions)
    again = factory(env)
    obs, _ = env.reset(seed=0)
    second = again.act(obs)
    for agent in env.agents:
        np.testing.assert_array_equal(first[agent], second[agent])
    # Batched and SB3-style forms on the other shells.
    vec = formation_env.vector_env(4, scenario=scenario)
    batch, _ = vec.reset(seed=0)
    out = controller.act_batch(batch)
    assert out.shape == (4, env.num_agents, 2) and np.all(np.abs(out) <= 1)
    np.testing.assert_array_equal(out, controller.act_batch(batch))
    gym_env = gym.make(formation_env.gym_id(scenario))
    joint, _ = gym_env.reset(seed=0)
    action, state = controller.predict(joint, deterministic=True)
    assert action.shape == gym_env.action_space.shape and state is None
    # Same start as env 0 of the batch; one row instead of four may round differently.
    np.testing.assert_allclose(action, out[0].ravel(), atol=1e-5)


def test_learned_controllers_are_found_by_name():
    from formation_env.policy import available_controllers, load_controller

    if "ppo" not in available_controllers():
        pytest.skip("entry points not installed (pip install -e .)")
    env = formation_env.vector_env(1, scenario="pair")
    assert load_controller("ppo", env).name == "ppo"
    with pytest.raises(ModelLoadError, match="trained for 3 robots"):
        ppo(env, model=pretrained()[("triangle", "ppo")])


def test_shipped_models_carry_no_local_paths():
    import json
    import zipfile
    from pathlib import Path

    import agents

    folder = Path(agents.__file__).parent / "pretrained"
    zips = sorted(folder.glob("*.zip"))
    assert zips
    for path in zips:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        assert data["tensorboard_log"] is None, path.name


def test_init_from_with_another_residual_scale_keeps_the_applied_residual(tmp_path):
    from agents.residual import compose
    from agents.train import _load_init_weights, build_model

    first = train(
        tiny_config(tmp_path, algo="residual_ppo", total_timesteps=256, run_name="half")
    )
    assert first.metadata["residual_scale"] == 0.5
    saved, _ = load_model(first.model_path)
    cfg = tiny_config(
        tmp_path, algo="residual_ppo", run_name="probe", residual_scale=1.0
    )
    from agents.residual import make_base

    env = FormationVecEnv(
        cfg.num_teams,
        base=make_base(formation_env.parallel_env(scenario="pair")),
        residual_scale=1.0,
        scenario="pair",
        **cfg.env_kwargs,
    )
    wider = build_model(cfg, env)
    _load_init_weights(wider, first.model_path, cfg)
    obs = torch.as_tensor(env.reset())
    with torch.no_grad():
        old = saved.policy.get_distribution(obs).distribution
        new = wider.policy.get_distribution(obs).distribution
    # Same distribution of applied residuals scale * a: means and stds scale by 1/2.
    torch.testing.assert_close(new.mean * 1.0, old.mean * 0.5)
    torch.testing.assert_close(new.stddev * 1.0, old.stddev * 0.5)
    base = np.zeros((len(obs), 2), np.float32)
    inside = np.clip(old.mean.numpy(), -0.99, 0.99)
    np.testing.assert_allclose(
        compose(base, inside / 2, 1.0), compose(base, inside, 0.5), atol=1e-6
    )


def test_init_from_a_model_without_obstacle_slots_acts_the_same(tmp_path):
    """--obstacle-slots widens the network; the new inputs start with zero weight."""
    from agents.controller import LearnedController

    first = train(
        tiny_config(
            tmp_path,
            scenario="mix",
            algo="ppo",
            scenarios=["pair:2", "triangle:2"],
            k_neighbours=3,
            total_timesteps=256,
            batch_size=64,  # divides the 10 robots x 32 steps of a rollout
            run_name="narrow",
        )
    )
    wide = train(
        tiny_config(
            tmp_path,
            scenario="mix",
            algo="ppo",
            scenarios=["pair:2", "corridor:2"],
            k_neighbours=3,
            obstacle_slots=4,
            total_timesteps=1,
            batch_size=64,
            n_epochs=1,
            learning_rate=1e-12,
            run_name="wide",
            init_from=str(first.model_path),
        )
    )
    assert wide.metadata["observation"] == {"kind": "k_nearest", "k": 3, "obstacles": 4}
    for scenario in ("triangle", "corridor"):
        env = formation_env.vector_env(3, scenario=scenario)
        obs, _ = env.reset(seed=4)
        a = LearnedController(env, first.model_path, check_task=False).act_batch(obs)
        b = LearnedController(env, wide.model_path, check_task=False).act_batch(obs)
        np.testing.assert_allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="obstacle_slots must be 0 or 4"):
        tiny_config(
            tmp_path,
            scenario="mix",
            scenarios=["pair:2"],
            k_neighbours=3,
            obstacle_slots=2,
        )
    with pytest.raises(ValueError, match="needs --k-neighbours"):
        tiny_config(tmp_path, obstacle_slots=4)
    with pytest.raises(ValueError, match="obstacle_slots must be 0 or 4"):
        FormationVecEnv(2, k_neighbours=3, obstacle_slots=3, scenario="pair")
    with pytest.raises(ValueError, match="needs k_neighbours"):
        FormationVecEnv(2, obstacle_slots=4, scenario="pair")


def test_distill_fits_a_plain_policy_to_its_teacher(tmp_path):
    """DAgger from the vector field on the pair: the student copies the teacher."""
    from agents.controller import LearnedController
    from agents.distill import _Recorder
    from agents.train import build_model

    cfg = tiny_config(tmp_path, distill_from="vector_field", distill_rounds=1)
    env = FormationVecEnv(cfg.num_teams, scenario="pair", **cfg.env_kwargs)
    fresh = build_model(cfg, env)
    result = train(cfg)
    record = result.metadata["distill"]
    assert [r["actor"] for r in record["rounds"]] == ["teacher", "student"]
    assert record["rounds"][0]["success"]["pair"] == 1.0
    assert record["rounds"][1]["samples"] > record["rounds"][0]["samples"] > 0
    # On fresh starts the distilled policy is far closer to the teacher than before.
    probe = formation_env.vector_env(4, scenario="pair", autoreset=False)
    obs, _ = probe.reset(seed=123)
    teacher = formation_env.policy.load_controller("vector_field", probe)
    target = teacher.act_batch(obs)
    student = LearnedController(probe, fresh, result.metadata)
    before = np.mean((student.act_batch(obs) - target) ** 2)
    after = np.mean(
        (
            LearnedController(probe, result.model, result.metadata).act_batch(obs)
            - target
        )
        ** 2
    )
    assert after < 0.5 * before
    recorded = _Recorder(probe, teacher, student, acts=False).act_batch(obs)
    assert isinstance(recorded, np.ndarray)
    np.testing.assert_array_equal(recorded, target)


def test_distill_fits_a_residual_student_to_its_teacher(tmp_path):
    """A residual student of Khatib's law over the paper's field (its base).

    Its labels are the residuals that take its base to the teacher's action; on the
    teacher's own states of fresh episodes the fitted residual is far closer to
    them than the fresh policy's.
    """
    from agents.controller import LearnedController
    from agents.distill import _Recorder, residual_target
    from agents.inference import compiled
    from agents.suite import training_env
    from agents.train import build_model
    from formation_env.rollout import rollout

    cfg = tiny_config(
        tmp_path,
        algo="residual_ppo",
        distill_from="khatib",
        distill_rounds=2,
        num_teams=8,
        total_timesteps=0,
        eval_every=0,
    )
    fresh = build_model(cfg, training_env(cfg)[0])
    result = train(cfg)
    assert result.metadata["algo"] == "residual_ppo"
    assert len(result.metadata["distill"]["rounds"]) == 3
    probe = formation_env.vector_env(4, scenario="pair", autoreset=False, max_cycles=40)
    teacher = formation_env.policy.load_controller("khatib", probe)
    student = LearnedController(probe, result.model, result.metadata)
    recorder = _Recorder(probe, teacher, student, acts=False)
    rollout(recorder, probe, seed=123)
    inputs, labels = np.concatenate(recorder.inputs), np.concatenate(recorder.targets)
    error = [
        np.mean((np.clip(compiled(m.policy)(inputs), -1, 1) - labels) ** 2)
        for m in (fresh, result.model)
    ]
    assert error[1] < 0.6 * error[0], error
    # The recorder returns the teacher's action and records the residual label.
    probe = formation_env.vector_env(4, scenario="pair", autoreset=False)
    obs, _ = probe.reset(seed=5)
    recorder = _Recorder(probe, teacher, student, acts=False)
    target = teacher.act_batch(obs)
    np.testing.assert_array_equal(recorder.act_batch(obs), target)
    _, base = student.policy_input(obs)
    label = residual_target(target, base, student.residual_scale)
    np.testing.assert_array_equal(recorder.targets[0], label.reshape(-1, 2))


def test_residual_target_inverts_the_composition_and_clips():
    from agents.distill import residual_target
    from agents.residual import compose

    base = np.array([[0.2, -0.9], [0.0, 0.0]])
    target = np.array([[0.4, -0.8], [1.0, -1.0]], np.float32)
    label = residual_target(target, base, 0.5)
    np.testing.assert_allclose(label, [[0.4, 0.2], [1.0, -1.0]], rtol=1e-6)
    np.testing.assert_allclose(compose(base, label, 0.5)[0], target[0], rtol=1e-6)
    assert label.dtype == np.float32
    for bad in (0.0, -0.5, float("nan")):
        with pytest.raises(ValueError, match="scale must be a positive finite"):
            residual_target(target, base, bad)


def test_a_mix_model_records_each_scenarios_task_family(tmp_path):
    from agents.train import _task_fields

    cfg = tiny_config(
        tmp_path, scenario="mix", scenarios=["pair:2", "paper_exp1:1"], k_neighbours=3
    )
    fields = _task_fields(cfg, None)
    assert "d" not in fields["task"] and fields["task"]["dt"] == 0.01
    d = {name: family["d"] for name, family in fields["tasks"].items()}
    assert d["pair"] == 0.2 and abs(d["paper_exp1"] - 0.14 * 2**0.5) < 1e-12


def test_curriculum_runs_stages_in_order_and_continues(tmp_path, monkeypatch):
    from agents import curriculum as cur

    tiny = dict(TINY, total_timesteps=256)
    stages = (
        cur.Stage(
            "first",
            tiny | {"distill_from": "vector_field", "distill_rounds": 0},
            from_previous=False,
        ),
        cur.Stage("second", tiny | {"learning_rate": 1e-4}),
    )
    monkeypatch.setitem(
        cur.CURRICULA, "tiny", cur.Curriculum("tiny", "pair", "ppo", stages)
    )
    common = {"out": str(tmp_path), "progress_bar": False, "tensorboard": False}
    first_dir, second_dir = cur.stage_dirs("tiny", tmp_path)
    calls = {"n": 0}
    original = FormationVecEnv.step_wait

    def fail_in_second_stage(self):
        if (first_dir / "model.json").is_file():
            calls["n"] += 1
            if calls["n"] == 10:
                raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(FormationVecEnv, "step_wait", fail_in_second_stage)
    with pytest.raises(KeyboardInterrupt):
        cur.run_curriculum("tiny", **common)
    assert cur._finished(first_dir) and not cur._finished(second_dir)
    stamp = (first_dir / "model.json").stat().st_mtime_ns
    monkeypatch.setattr(FormationVecEnv, "step_wait", original)
    result = cur.run_curriculum("tiny", **common)
    assert (first_dir / "model.json").stat().st_mtime_ns == stamp  # not rerun
    assert result.metadata["train_config"]["init_from"] == str(first_dir / "model.zip")
    assert result.metadata["train_config"]["learning_rate"] == 1e-4
    assert cur._finished(second_dir)
    # Done: a third call trains nothing and returns the last stage's model.
    again = cur.run_curriculum("tiny", **common)
    assert again.model_path == second_dir / "model.zip" and again.model is None
    with pytest.raises(ValueError, match="unknown curriculum"):
        cur.run_curriculum("nope")


def test_shipped_curricula_build_valid_configs(tmp_path):
    from agents.curriculum import CURRICULA, stage_configs

    for name in CURRICULA:
        configs = stage_configs(name, out=str(tmp_path))
        assert configs and all(c.run_dir.parent == tmp_path for c in configs)
        for before, after in zip(configs, configs[1:], strict=False):
            previous = str(before.run_dir / "model.zip")
            assert previous in (after.init_from, after.distill_from) or (
                after.init_from is None
            )


def test_a_stage_uses_the_previous_model_as_weights_or_teacher():
    from agents.curriculum import Stage

    assert Stage("copy", previous_as="distill_from").previous_as == "distill_from"
    with pytest.raises(ValueError, match="previous_as must be"):
        Stage("copy", previous_as="teacher")


def test_an_interrupted_dagger_fit_resumes_after_its_last_round(tmp_path, monkeypatch):
    """Ctrl-C in round 2 of 3: ``--resume`` goes on from round 2, with the same model."""
    import agents.distill as distill_module
    from agents.distill_state import FOLDER

    def config(name, **extra):
        settings = dict(total_timesteps=0, distill_from="vector_field",
                        distill_rounds=2, eval_every=0, run_name=name)  # fmt: skip
        return tiny_config(tmp_path, **(settings | extra))

    clean = train(config("clean"))
    collect, rounds_run = distill_module._collect, []

    def interrupted(cfg, model, meta, round_, teams):
        if round_ == 2 and not cfg.resume:
            raise KeyboardInterrupt
        rounds_run.append(round_)
        return collect(cfg, model, meta, round_, teams)

    monkeypatch.setattr(distill_module, "_collect", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(config("stopped"))
    kept = tmp_path / "stopped" / FOLDER
    assert sorted(p.name for p in kept.iterdir()) == [
        "policy_1.pt", "progress.json", "round_0.npz", "round_1.npz",
    ]  # fmt: skip
    with pytest.raises(FileExistsError, match="--resume"):
        train(config("stopped"))
    with pytest.raises(ValueError, match="distill_rounds: 2 -> 3"):
        train(config("stopped", resume=True, distill_rounds=3))
    rounds_run.clear()
    resumed = train(config("stopped", resume=True))
    assert rounds_run == [2]  # rounds 0 and 1 were not run again
    assert not kept.exists()  # the run ended: its samples are removed
    before, after = clean.model.policy.state_dict(), resumed.model.policy.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    strip = [{k: r[k] for k in ("actor", "samples", "mse")} for r in
             clean.metadata["distill"]["rounds"]]  # fmt: skip
    assert strip == [
        {k: r[k] for k in ("actor", "samples", "mse")}
        for r in resumed.metadata["distill"]["rounds"]
    ]


def test_dagger_state_removes_only_its_own_files_and_names_a_torn_one(tmp_path):
    from types import SimpleNamespace

    from agents.distill_state import FOLDER, discard, resume_fit

    folder = tmp_path / FOLDER
    folder.mkdir()
    for name in ("round_0.npz", "policy_3.pt", "progress.json", "notes.txt"):
        (folder / name).write_text("x")
    discard(tmp_path)
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]  # not ours: kept
    (folder / "notes.txt").unlink()
    discard(tmp_path)
    assert not folder.exists()
    folder.mkdir()
    (folder / "progress.json").write_text('{"round": 1')  # torn
    cfg = SimpleNamespace(run_dir=tmp_path, resume=True)
    with pytest.raises(ValueError, match="cannot be read.*remove that folder"):
        resume_fit(cfg, policy=None)
    assert resume_fit(SimpleNamespace(run_dir=tmp_path, resume=False), None) is None


def test_a_distilled_policy_may_skip_ppo(tmp_path, capsys):
    """--total-timesteps 0 with --distill-from: the DAgger fit, evaluated, no PPO."""
    cfg = tiny_config(
        tmp_path,
        total_timesteps=0,
        distill_from="vector_field",
        distill_rounds=1,
        eval_every=0,
    )
    result = train(cfg)
    assert result.metadata["total_timesteps"] == 0
    assert len(result.metadata["distill"]["rounds"]) == 2
    assert 0.0 <= result.metadata["evaluation"]["success_rate"] <= 1.0
    assert result.model_path.is_file()
    # Each round reports its progress (rounds take minutes on a mixture).
    progress = capsys.readouterr().err
    assert "DAgger round 0/1 (teacher's rollouts)" in progress
    assert "DAgger round 1/1 (student's rollouts)" in progress
    # PPO's clock starts after the fit; the fit keeps its own time.
    assert result.metadata["distill"]["wall_time_s"] > 0
    with pytest.raises(ValueError, match="0 needs --distill-from"):
        tiny_config(tmp_path, total_timesteps=0)
