"""A metric declared once reaches every shell, TorchRL's spec and a benchmark row.

The metric registry (``formation_env.metrics``) and the schema's tables
(``formation_env.schema``) are the one declaration; nothing else names a metric. A
metric registered here is checked in the infos of the parallel env, the AEC env,
``gym.make``, ``gym.make_vec`` (against Gymnasium's own ``SyncVectorEnv``),
``vector_env``, in the TorchRL env's spec and data, and in the benchmark's records and
summary row; the built-in episode fields are checked in the same places.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import formation_env
from formation_env.bench.aggregate import row_keys, summary_row
from formation_env.bench.runner import Chunk, run_chunk
from formation_env.metrics import Metric, register_metric, unregister_metric
from formation_env.schema import DISPLAY, EPISODE_FIELDS, EPISODE_KEYS

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*observation space.*infinity", "ignore:.*Box observation space.*"
)

NAME = "peak_heading_spread"
KEY = "formation_episode_" + NAME
KW = {"scenario": "pair", "max_cycles": 3}


def _spread(view):
    return np.ptp(view.poses[..., 2], axis=1)


@pytest.fixture
def metric():
    register_metric(Metric(NAME, "largest spread of the headings", "rad",
                           aggregate="max", accumulate="max", step=_spread))  # fmt: skip
    yield NAME
    unregister_metric(NAME)


def _run_parallel(env):
    env.reset(seed=0)
    while env.agents:
        *_, infos = env.step({a: np.array([0.5, -0.5]) for a in env.agents})
    return infos


def test_a_registered_metric_is_in_every_single_team_shell(metric):
    infos = _run_parallel(formation_env.parallel_env(**KW))
    for info in infos.values():
        assert info["formation_episode_done"] and info[KEY] >= 0.0
        assert isinstance(info[metric], float)
        assert formation_env.episode_from_info(info)[metric] == info[KEY]
    aec = formation_env.env(**KW)
    aec.reset(seed=0)
    seen = {}
    for _agent in aec.agent_iter():
        _, _, term, trunc, info = aec.last()
        seen = info
        aec.step(None if term or trunc else np.array([0.5, -0.5]))
    assert seen[KEY] == infos["robot_0"][KEY] and metric in seen
    single = gym.make("formation_env/Pair-v0", max_cycles=3)
    _, info = single.reset(seed=0)
    assert info[KEY] == 0.0 and metric in info
    done = False
    while not done:
        _, _, term, trunc, info = single.step(np.tile([0.5, -0.5], 2))
        done = term or trunc
    assert info[KEY] == infos["robot_0"][KEY]


def test_a_registered_metric_is_in_the_batched_shells(metric):
    env = formation_env.vector_env(2, **KW)
    env.reset(seed=0)
    for _ in range(3):
        *_, infos = env.step(np.full((2, 2, 2), 0.5))
    assert infos[metric].shape == (2,) and infos["_formation_episode"].all()
    assert infos["formation_episode"][metric].shape == (2,)
    ours = gym.make_vec("formation_env/Pair-v0", 2, vectorization_mode="vector_entry_point",
                        max_cycles=3)  # fmt: skip
    sync = gym.make_vec("formation_env/Pair-v0", 2, vectorization_mode="sync", max_cycles=3)
    a, b = ours.reset(seed=0), sync.reset(seed=0)
    assert data_equivalence(a[1], b[1], exact=True) and metric in a[1]
    for _ in range(3):
        a = ours.step(np.full((2, 4), 0.5, np.float32))
        b = sync.step(np.full((2, 4), 0.5, np.float32))
        assert data_equivalence(a[4], b[4], exact=True)
    assert KEY in a[4] and a[4]["formation_episode_done"].all()


def test_a_registered_metric_is_in_torchrls_spec_and_data(metric):
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    env = formation_env.torchrl_env(2, **KW)
    info_spec = env.observation_spec["robot", "info"]
    assert {metric, KEY} <= set(info_spec.keys())
    assert {"formation_episode_" + k for k in EPISODE_KEYS} <= set(info_spec.keys())
    data = env.rollout(3, break_when_any_done=False)
    assert data["next", "robot", "info", KEY].shape == (2, 3, 2)
    check_env_specs(env)


def test_a_registered_metric_is_in_a_benchmark_record_and_row(metric):
    chunk = Chunk(0, "vector_field", "vector_field", {}, "pair", {"max_cycles": 20},
                  seed=0, first=0, count=2, record=frozenset({0, 1}))  # fmt: skip
    messages = []
    run_chunk(chunk, messages.append)
    records = [body for kind, body in messages if kind == "episode"]
    assert len(records) == 2, messages
    assert all(isinstance(r[metric], float) for r in records)
    assert set(EPISODE_KEYS) <= set(records[0])
    row = summary_row("vector_field", "pair", 2, records)
    assert metric in row_keys() and row[metric] == max(r[metric] for r in records)


def test_the_episode_table_is_the_registrys_and_the_tables_headers():
    names = [m.name for m in formation_env.metrics.episode_metrics()][: len(EPISODE_FIELDS)]
    assert names == list(EPISODE_KEYS)
    assert set(DISPLAY) <= set(row_keys())
    env = formation_env.parallel_env(**KW)
    _, infos = env.reset(seed=0)
    flat = {"formation_episode_" + k for k in EPISODE_KEYS}
    assert flat <= set(infos["robot_0"])
    absent = [f.key for f in EPISODE_FIELDS if f.absent]
    assert absent == ["time_to_formation_s"]
    infos = _run_parallel(formation_env.parallel_env(**KW))
    assert infos["robot_0"]["formation_episode_time_to_formation_s"] == float("inf")
