"""formation_env.torchrl_env: a TorchRL EnvBase over the batched core."""

import numpy as np
import pytest

import formation_env

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from formation_env.envs.torchrl_env import INFO_KEYS  # noqa: E402


def test_specs_pass_torchrls_check_and_are_grouped_per_robot():
    env = formation_env.torchrl_env(3, scenario="triangle", max_cycles=8)
    assert isinstance(env, EnvBase) and env.batch_size == torch.Size([3])
    check_env_specs(env)
    n, obs_dim = 3, formation_env.ObsLayout(3).size
    assert env.group_map == {"robot": ["robot_0", "robot_1", "robot_2"]}
    assert env.observation_spec["robot", "observation"].shape == (3, n, obs_dim)
    assert env.action_spec["robot", "action"].shape == (3, n, 2)
    assert env.reward_spec["robot", "reward"].shape == (3, n, 1)
    assert set(env.observation_spec["robot", "info"].keys()) == set(INFO_KEYS)
    # The info keys are those of a robot's parallel_env info.
    _, infos = formation_env.parallel_env(scenario="triangle").reset(seed=0)
    assert set(infos["robot_0"]) == set(INFO_KEYS)


def test_rollout_crosses_episode_ends_with_reset_masks():
    env = formation_env.torchrl_env(4, scenario="pair", max_cycles=10)
    td = env.rollout(25, break_when_any_done=False)
    assert td.batch_size == torch.Size([4, 25])
    done = td["next", "done"][..., 0]
    assert done.sum(dim=1).tolist() == [2, 2, 2, 2]  # steps 10 and 20
    info = td["next", "robot", "info"]
    ended = info["formation_episode_done"][..., 0].bool()
    assert torch.equal(ended, done)
    assert (info["formation_episode_length"][..., 0][ended] == 10).all()
    assert torch.equal(td["next", "truncated"], td["next", "done"])


def test_partial_reset_touches_only_the_masked_environments():
    env = formation_env.torchrl_env(4, scenario="pair", max_cycles=50)
    env.set_seed(11)
    first = env.reset()
    env.rollout(5, auto_reset=False, tensordict=first)
    mask = torch.tensor([[True], [False], [False], [True]])
    out = env.reset(TensorDict({"_reset": mask}, batch_size=[4]))
    assert env.core.t.tolist() == [0, 5, 5, 0]
    assert not out["done"].any()


def test_seeded_environment_follows_parallel_env_with_seed_plus_index():
    env = formation_env.torchrl_env(3, scenario="pair", max_cycles=20)
    env.set_seed(5)
    td = env.reset()
    par = formation_env.parallel_env(scenario="pair", max_cycles=20)
    obs, _ = par.reset(seed=5 + 2)
    assert np.array_equal(
        td["robot", "observation"][2].numpy(), np.stack(list(obs.values()))
    )
    action = torch.full((3, 2, 2), 0.5)
    td.set(("robot", "action"), action)
    td = env.step(td)
    obs, rewards, *_ = par.step({a: np.full(2, 0.5) for a in par.agents})
    assert np.array_equal(
        td["next", "robot", "observation"][2].numpy(), np.stack(list(obs.values()))
    )
    assert np.allclose(
        td["next", "robot", "reward"][2, :, 0].numpy(), list(rewards.values())
    )


def test_import_of_formation_env_stays_free_of_torch():
    import subprocess
    import sys

    code = "import sys, formation_env; print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
