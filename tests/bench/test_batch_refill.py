"""Batches that stay full: refilled episodes equal one-at-a-time ones.

A finished environment starts the next pending episode of its row (a partial reset)
when the controller declares ``reset_envs(mask)``; every other controller (a learned
one) runs in the fixed groups it ran in before, so its records do not change.
"""

import textwrap

import numpy as np
import pytest

import formation_env
from formation_env.bench.runner import (
    FIXED_BATCH_SIZE,
    MAX_DEFAULT_BATCH,
    ROBOTS_PER_STEP,
    Chunk,
    default_batch_size,
    run_chunk,
)
from formation_env.rollout import refills, rollout, rollout_seeds

# Episodes that end on success: their lengths differ, so slots free up early.
ENV = {"max_cycles": 600, "terminate_on_success": True}

DECLARED = textwrap.dedent(
    '''
    """The paper's vector field, declared batch-invariant (a test's controller)."""
    from baselines.controllers import VectorFieldController


    class RefilledField(VectorFieldController):
        def reset_envs(self, mask):
            """Stateless, and numpy's elementwise law: nothing to forget."""
    '''
)


class _Towards:
    """Front points towards their slots; counts the partial resets it is told of."""

    def __init__(self, env):
        self.sl = env.task.layout.slices["formation_error"]
        self.masks = []

    def reset_envs(self, mask):
        self.masks.append(np.array(mask))

    def act_batch(self, obs):
        return np.clip(8.0 * obs[..., self.sl], -1.0, 1.0)


def _alone(seed, **kwargs):
    env = formation_env.vector_env(1, autoreset=False, **kwargs)
    return rollout(_Towards(env), env, seed, trace=True, stride=40)[0]


def _same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key


def test_refilled_episodes_equal_one_at_a_time_runs():
    kwargs = {"scenario": "pair", **ENV}
    env = formation_env.vector_env(3, autoreset=False, **kwargs)
    controller = _Towards(env)
    seeds = [4, 5, 6, 7, 8, 9, 10]
    seen = []
    episodes = rollout_seeds(
        controller, env, seeds, trace=[0, 5], stride=40, on_episode=seen.append
    )
    assert [e.seed for e in episodes] == seeds
    assert sorted(e.seed for e in seen) == seeds
    assert len({e.metrics["length"] for e in episodes}) > 1
    # Four refills, each of the environments that had just finished.
    assert sum(int(m.sum()) for m in controller.masks) == len(seeds) - 3
    for k, seed in enumerate(seeds):
        one = _alone(seed, **kwargs)
        _same(episodes[k].metrics, one.metrics)
        if k in (0, 5):
            for key, value in episodes[k].trajectory.items():
                assert np.array_equal(value, one.trajectory[key]), key
        else:
            assert episodes[k].trajectory is None


def test_rollout_seeds_refuses_what_it_cannot_run():
    env = formation_env.vector_env(3, autoreset=False, scenario="pair")
    with pytest.raises(ValueError, match="at least one seed per environment"):
        rollout_seeds(_Towards(env), env, [0, 1])
    with pytest.raises(ValueError, match="non-negative integer seeds"):
        rollout_seeds(_Towards(env), env, [0, 1, -2])

    class Undeclared:
        def act_batch(self, obs):
            return np.zeros(obs.shape[:2] + (2,))

    assert not refills(Undeclared()) and refills(_Towards(env))
    with pytest.raises(ValueError, match="reset_envs"):
        rollout_seeds(Undeclared(), env, [0, 1, 2, 3])
    auto = formation_env.vector_env(3, scenario="pair")
    with pytest.raises(ValueError, match="autoreset=False"):
        rollout_seeds(_Towards(auto), auto, [0, 1, 2])


def _records(chunk):
    messages = []
    run_chunk(chunk, messages.append)
    assert messages[-1] == ("done", chunk.chunk_id), messages[-1]
    records = {
        p["episode"]: {k: v for k, v in p.items() if k != "wall_s"}
        for kind, p in messages
        if kind == "episode"
    }
    traces = {p[1]: p[2] for kind, p in messages if kind == "trace"}
    return records, traces


def _chunk(target, scenario, first, count, batch=None, record=None, trace=()):
    record = range(first, first + count) if record is None else record
    return Chunk(
        0, "row", target, {}, scenario, dict(ENV), 11, first, count,
        frozenset(record), frozenset(trace), "id", batch,
    )  # fmt: skip


@pytest.fixture()
def declared(tmp_path, monkeypatch):
    (tmp_path / "refilled_field.py").write_text(DECLARED)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "refilled_field:RefilledField"


@pytest.mark.parametrize("scenario", ["pair", "triangle"])
def test_a_refilled_chunk_gives_the_records_of_single_episodes(declared, scenario):
    refilled, traces = _records(_chunk(declared, scenario, 0, 6, 2, trace=[0, 3]))
    assert sorted(refilled) == list(range(6))
    assert len({r["length"] for r in refilled.values()}) > 1
    for e in range(6):
        alone, alone_traces = _records(_chunk(declared, scenario, e, 1, trace=[e]))
        assert refilled[e] == alone[e]
        if e in (0, 3):
            for key, value in traces[e].items():
                assert np.array_equal(value, alone_traces[e][key]), key


def test_a_resumed_refilled_chunk_runs_only_the_missing_episodes(declared):
    whole, _ = _records(_chunk(declared, "pair", 0, 6, 4))
    part, _ = _records(_chunk(declared, "pair", 0, 6, 4, record=[1, 4, 5]))
    assert sorted(part) == [1, 4, 5]
    assert all(part[e] == whole[e] for e in part)


def test_a_learned_controller_keeps_its_fixed_groups():
    pytest.importorskip("agents")
    from formation_env.policy import load_controller

    try:
        ppo = load_controller("ppo", formation_env.vector_env(1, scenario="pair"))
    except LookupError as error:
        pytest.skip(f"no shipped ppo model for pair: {error}")
    # Its batched products round with the batch: it cannot be refilled.
    assert not refills(ppo)
    grouped, _ = _records(_chunk("ppo", "pair", 0, 5, 2))
    for first in (0, 2, 4):
        count = min(2, 5 - first)
        old, _ = _records(_chunk("ppo", "pair", first, count))
        assert all(grouped[e] == old[e] for e in old)
    assert sorted(grouped) == list(range(5))


def test_default_batch_size_by_team_size_and_controller():
    env = formation_env.vector_env(1, scenario="pair")
    declared, undeclared = _Towards(env), object()
    assert default_batch_size(3, declared) == ROBOTS_PER_STEP // 3
    assert default_batch_size(1, declared) == MAX_DEFAULT_BATCH
    assert default_batch_size(10_000, declared) == 1
    assert default_batch_size(3, undeclared) == FIXED_BATCH_SIZE
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="n_agents must be an integer"):
            default_batch_size(bad, declared)


def test_a_chunk_refuses_a_bad_batch():
    for bad in (0, -3, 2.0, True):
        with pytest.raises(ValueError, match="batch must be an integer >= 1"):
            _chunk("vector_field", "pair", 0, 4, bad)


@pytest.mark.parametrize(
    "target", ["vector_field", "khatib", "cbf", "shield:vector_field"]
)
def test_the_analytic_laws_refill_and_give_the_records_of_single_episodes(target):
    pytest.importorskip("baselines")
    from formation_env.policy import load_controller

    env = formation_env.vector_env(2, autoreset=False, scenario="pair", **ENV)
    assert refills(load_controller(target, env))
    refilled, _ = _records(_chunk(target, "pair", 0, 5, 2))
    assert sorted(refilled) == list(range(5))
    assert len({r["length"] for r in refilled.values()}) > 1
    for e in range(5):
        alone, _ = _records(_chunk(target, "pair", e, 1))
        assert refilled[e] == alone[e], (target, e)


def test_a_shield_refills_only_when_its_inner_controller_does():
    pytest.importorskip("baselines")
    from baselines.shield import ShieldController

    env = formation_env.vector_env(2, autoreset=False, scenario="triangle")

    class Fixed:
        name = "fixed"

        def act_batch(self, obs):
            return np.zeros(obs.shape[:2] + (2,), dtype=np.float32)

    assert not refills(ShieldController(env, Fixed()))
    assert refills(ShieldController(env, "vector_field"))


def test_the_warm_up_runs_once_per_row_kind_and_changes_no_record(monkeypatch):
    """A compiled controller's first chunk in a process runs one untimed episode first.

    It loads the fused loop's machine code outside the chunk's stepping time; the
    chunk's records are those of a process that had already run the row.
    """
    import formation_env.rollout as rollout_module
    from formation_env.bench import runner

    monkeypatch.setattr(runner, "_WARMED", set())
    calls = []
    real = rollout_module.rollout

    def counted(controller, env, *args, **kwargs):
        calls.append(env.num_envs)
        return real(controller, env, *args, **kwargs)

    monkeypatch.setattr(rollout_module, "rollout", counted)
    chunk = _chunk("vector_field", "triangle", 0, 4, 2, trace=[1])
    first, first_traces = _records(chunk)
    assert calls == [1], "one warm-up episode, on a one-environment copy"
    again, again_traces = _records(chunk)
    assert calls == [1], "the second chunk of the row kind is not warmed again"
    assert first == again
    for key, value in first_traces[1].items():
        assert np.array_equal(value, again_traces[1][key]), key
    _records(_chunk("vector_field", "pair", 0, 2, 2))
    assert calls == [1, 1], "another scenario is another row kind"
    _records(_chunk("shield:vector_field", "pair", 0, 2, 2))
    _records(_chunk("vector_field", "corridor", 0, 1, 1))  # obstacles: Python steps
    assert calls == [1, 1], "a controller without a compiled loop is not warmed"
