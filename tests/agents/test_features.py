"""The DeepSets extractor: permutation invariance over neighbour slots, any team size."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import formation_env  # noqa: E402
from agents.features import NeighbourSetFeatures  # noqa: E402
from formation_env.neighbours import knn_layout  # noqa: E402


def _policy(k, extra=0, obstacles=0):
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    torch.manual_seed(0)
    dim = knn_layout(k, obstacles=obstacles).size + extra
    return ActorCriticPolicy(
        spaces.Box(-np.inf, np.inf, (dim,), np.float32),
        spaces.Box(-1.0, 1.0, (2,), np.float32),
        lambda _: 0.0,
        net_arch=[32, 32],
        activation_fn=torch.nn.Tanh,
        features_extractor_class=NeighbourSetFeatures,
        features_extractor_kwargs={"k": k, "extra": extra, "width": 16}
        | ({"obstacles": obstacles, "obstacle_width": 8} if obstacles else {}),
    )


def _permute(obs, k, perm):
    """Reorder the neighbour slots of k-nearest observations (extra entries kept)."""
    layout = knn_layout(k)
    core = obs[..., : layout.size]
    out = obs.copy()
    for name in layout.fields:
        if name.startswith("neighbour_"):
            axis = obs.ndim - 1  # the slot axis of a field (B, k, ...)
            field = np.take(layout.get(core, name), perm, axis=axis)
            out[..., layout.slices[name]] = field.reshape(obs.shape[:-1] + (-1,))
    return out


@pytest.mark.parametrize("scenario", ["triangle", "crowd10"])
@pytest.mark.parametrize("extra", [0, 2])
def test_permuting_neighbour_slots_keeps_the_action(scenario, extra):
    k = 5
    env = formation_env.vector_env(
        4, scenario=scenario, observation="k_nearest", k_neighbours=k
    )
    obs, _ = env.reset(seed=2)
    obs = obs.reshape(-1, obs.shape[-1])
    if extra:
        obs = np.concatenate([obs, np.full((len(obs), extra), 0.3, np.float32)], 1)
    policy = _policy(k, extra)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        base = policy._predict(torch.as_tensor(obs), deterministic=True).numpy()
        for _ in range(5):
            perm = rng.permutation(k)
            other = _permute(obs, k, perm)
            assert not np.array_equal(other, obs) or scenario == "triangle"
            out = policy._predict(torch.as_tensor(other), deterministic=True).numpy()
            np.testing.assert_allclose(out, base, atol=1e-5)


def test_padding_slots_do_not_count():
    """A triangle's two padding slots with garbage values change nothing."""
    k = 4
    env = formation_env.vector_env(
        2, scenario="triangle", observation="k_nearest", k_neighbours=k
    )
    obs, _ = env.reset(seed=0)
    obs = obs.reshape(-1, obs.shape[-1]).copy()
    layout = knn_layout(k)
    policy = _policy(k)
    noisy = obs.copy()
    pos = layout.get(noisy, "neighbour_positions").copy()
    pos[:, 2:] = 7.0
    noisy[:, layout.slices["neighbour_positions"]] = pos.reshape(len(obs), -1)
    with torch.no_grad():
        a = policy._predict(torch.as_tensor(obs), deterministic=True).numpy()
        b = policy._predict(torch.as_tensor(noisy), deterministic=True).numpy()
    np.testing.assert_allclose(a, b, atol=1e-6)


def _obstacle_obs(extra=2):
    env = formation_env.vector_env(
        3, scenario="obstacle_field", observation="k_nearest", k_neighbours=4
    )
    obs, _ = env.reset(seed=1)
    obs = obs.reshape(-1, obs.shape[-1])
    return np.concatenate([obs, np.full((len(obs), extra), 0.2, np.float32)], 1)


def test_permuting_obstacle_slots_keeps_the_action_and_padding_does_not_count():
    layout = knn_layout(4, obstacles=4)
    obs = _obstacle_obs()
    assert layout.get(obs[:, : layout.size], "obstacle_mask").all()
    policy = _policy(4, extra=2, obstacles=4)

    def act(o):
        with torch.no_grad():
            return policy._predict(torch.as_tensor(o), deterministic=True).numpy()

    discs = layout.get(obs[:, : layout.size], "obstacles")
    permuted = obs.copy()
    permuted[:, layout.slices["obstacles"]] = discs[:, [2, 0, 3, 1]].reshape(
        len(obs), -1
    )
    assert not np.array_equal(permuted, obs)
    np.testing.assert_allclose(act(permuted), act(obs), atol=1e-5)
    # Masking the two far discs and filling them with garbage = dropping them.
    masked = obs.copy()
    mask = np.array([1, 1, 0, 0], np.float32)
    masked[:, layout.slices["obstacle_mask"]] = mask
    garbage = masked.copy()
    garbage_discs = discs.copy()
    garbage_discs[:, 2:] = 9.0
    garbage[:, layout.slices["obstacles"]] = garbage_discs.reshape(len(obs), -1)
    np.testing.assert_allclose(act(garbage), act(masked), atol=1e-6)
    assert not np.allclose(act(masked), act(obs), atol=1e-6)


def test_obstacle_features_append_after_the_features_without_them():
    """The widened network's features start with the old network's (--init-from)."""
    from gymnasium import spaces

    obs = _obstacle_obs()
    narrow_layout = knn_layout(4)
    narrow_obs = np.concatenate(
        [obs[:, : narrow_layout.size], obs[:, -2:]], axis=1
    )  # the same observation without obstacle slots (they come last before extra)
    torch.manual_seed(0)
    narrow = NeighbourSetFeatures(
        spaces.Box(-np.inf, np.inf, narrow_obs.shape[1:], np.float32), 4, 2, 16
    )
    wide = NeighbourSetFeatures(
        spaces.Box(-np.inf, np.inf, obs.shape[1:], np.float32), 4, 2, 16, 4, 8
    )
    wide.phi.load_state_dict(narrow.phi.state_dict())
    with torch.no_grad():
        a = narrow(torch.as_tensor(narrow_obs))
        b = wide(torch.as_tensor(obs))
    assert b.shape[1] == a.shape[1] + 16
    torch.testing.assert_close(b[:, : a.shape[1]], a)
