"""The rollout helper against a hand-written loop, and the package's structure."""

import ast
import pathlib

import numpy as np
import pytest

import formation_env
from formation_env.rollout import rollout, run_episodes


class _Towards:
    """Front points towards their slots (a deterministic toy controller)."""

    def __init__(self, env):
        self.sl = env.task.layout.slices["formation_error"]
        self.resets = []

    def reset(self, seed=None):
        self.resets.append(seed)

    def act_batch(self, obs):
        return np.clip(8.0 * obs[..., self.sl], -1.0, 1.0)


def _by_hand(env, controller, seed):
    obs, _ = env.reset(seed=seed)
    metrics = {}
    while not env.done.all():
        obs, _, _, _, infos = env.step(controller.act_batch(obs))
        if "formation_episode" in infos:
            for b in np.flatnonzero(infos["_formation_episode"]):
                metrics[b] = {
                    k: v[b].item() for k, v in infos["formation_episode"].items()
                }
    return metrics


def test_rollout_gives_the_episodes_of_a_hand_written_loop():
    kwargs = dict(scenario="triangle", max_cycles=60, autoreset=False)
    env = formation_env.vector_env(5, **kwargs)
    controller = _Towards(env)
    episodes = rollout(controller, env, 7, trace=[1, 3], stride=7, commands=True)
    expected = _by_hand(formation_env.vector_env(5, **kwargs), _Towards(env), 7)
    assert controller.resets == [7]
    assert [e.seed for e in episodes] == [7, 8, 9, 10, 11]
    for e in episodes:
        assert e.metrics.keys() == expected[e.env].keys()
        for key, value in e.metrics.items():
            assert value == pytest.approx(expected[e.env][key], nan_ok=True)
        assert e.wall_s > 0
    traced = episodes[1].trajectory
    assert episodes[0].trajectory is None
    T = len(traced["time_s"])
    assert traced["time_s"][0] == 0 and traced["time_s"][-1] == pytest.approx(0.6)
    assert traced["poses"].shape == (T, 3, 3)
    assert traced["u"].shape == traced["wheels"].shape == (T, 3, 2)
    assert np.all(np.diff(traced["time_s"][:-1]) == pytest.approx(0.07))


def test_run_episodes_matches_rollout_and_chunks_do_not_matter():
    kwargs = dict(scenario="pair", max_cycles=30)
    whole = run_episodes(_Towards, 6, seed=3, chunk=6, **kwargs)
    chunked = run_episodes(_Towards, 6, seed=3, chunk=4, **kwargs)
    for key in whole:
        assert np.array_equal(whole[key], chunked[key], equal_nan=True)
    assert whole["length"].tolist() == [30] * 6 or whole["success"].any()


def test_rollout_refuses_an_autoresetting_env():
    env = formation_env.vector_env(2, scenario="pair")
    with pytest.raises(ValueError, match="autoreset=False"):
        rollout(_Towards(env), env, 0)


def test_a_dict_only_controller_runs_too():
    class DictOnly:
        def act(self, observations):
            return {a: np.zeros(2) for a in observations}

    env = formation_env.vector_env(2, scenario="pair", max_cycles=5, autoreset=False)
    episodes = rollout(DictOnly(), env, 0)
    assert [e.metrics["length"] for e in episodes] == [5, 5]


def test_each_episode_is_reported_once_though_its_env_stays_frozen():
    # Episodes that end on success end at different steps; the finished ones stay
    # frozen (and flagged finished) while the others run.
    kwargs = dict(scenario="pair", max_cycles=600, terminate_on_success=True)
    env = formation_env.vector_env(4, autoreset=False, **kwargs)
    seen = []
    episodes = rollout(_Towards(env), env, 4, on_episode=seen.append)
    assert len({e.metrics["length"] for e in episodes}) > 1
    assert sorted(e.env for e in seen) == [0, 1, 2, 3]


ROOT = pathlib.Path(formation_env.__file__).parent


def _module_imports():
    """Module-level imports between formation_env's modules."""
    mods = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        deps = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "formation_env"
            ):
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        mods[name] = deps
    return {k: {d for d in v if d in mods and d != k} for k, v in mods.items()}


def test_formation_env_has_no_import_circles():
    graph = _module_imports()
    state = {}

    def visit(node, path):
        state[node] = "open"
        for nxt in graph[node]:
            # A package importing its own submodules is how packages re-export.
            if nxt.startswith(node + "."):
                continue
            if state.get(nxt) == "open":
                raise AssertionError(f"import circle: {path + [nxt]}")
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for module in graph:
        if module not in state:
            visit(module, [module])


def test_no_function_in_formation_env_is_over_80_lines():
    long = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > 80:
                    long.append(f"{path.name}:{node.lineno} {node.name} ({lines})")
    assert long == []
