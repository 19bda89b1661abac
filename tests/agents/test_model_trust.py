"""A model file is data: its metadata has a schema, and nothing in it runs code.

Every test here starts from a shipped model copied to ``tmp_path`` and changes one
thing in it, as a file from elsewhere could.
"""

from __future__ import annotations

import io
import json
import sys
import zipfile

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import model_helpers  # noqa: E402
import torch  # noqa: E402
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from model_helpers import edit_meta, rewrite_zip  # noqa: E402
from stable_baselines3.common import policies  # noqa: E402

import formation_env  # noqa: E402
from agents.controller import LearnedController, ModelLoadError, load_model  # noqa: E402
from agents.model_file import SCHEMA, read_metadata, write_metadata  # noqa: E402
from agents.presets import pretrained  # noqa: E402
from formation_env.policy import check_params, load_controller, resolve  # noqa: E402

torch.set_num_threads(1)

SENTINEL = "trust_sentinel"
"""A module of the test's own that records being imported and called."""


@pytest.fixture
def sentinel(tmp_path, monkeypatch):
    """``trust_sentinel:boom`` on ``sys.path``; returns the file it writes if run."""
    marker = tmp_path / "ran"
    source = (
        "import pathlib\n"
        f"pathlib.Path({str(marker)!r}).write_text('imported')\n"
        "def boom(*args, **kwargs):\n"
        f"    pathlib.Path({str(marker)!r}).write_text('called')\n"
    )
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / f"{SENTINEL}.py").write_text(source)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.delitem(sys.modules, SENTINEL, raising=False)
    yield marker
    sys.modules.pop(SENTINEL, None)


def copy_model(tmp_path, key=("triangle", "residual_ppo"), name="model"):
    return model_helpers.copy_model(tmp_path, key, name)


def triangle():
    return formation_env.vector_env(1, scenario="triangle")


# ------------------------------------------------ 1. a base controller runs no code
@pytest.mark.parametrize(
    "base", [f"{SENTINEL}:boom", f"shield:{SENTINEL}:boom", "pydoc:pipepager"]
)
def test_a_base_named_as_module_attr_is_never_imported(tmp_path, sentinel, base):
    path = copy_model(tmp_path)
    edit_meta(path, base=base, base_params={})
    env = triangle()
    loaders = [
        lambda: LearnedController(env, path),
        # formation-bench --param residual_ppo.model=... and shield:residual_ppo
        lambda: load_controller("residual_ppo", env, model=str(path)),
        lambda: load_controller("shield:residual_ppo", env, model=str(path)),
    ]
    if not base.startswith("shield:"):  # a combinator's inner is read when built
        loaders.append(lambda: load_model(path))
    for load in loaders:
        with pytest.raises(ModelLoadError, match="never as 'module:attr'"):
            load()
    assert not sentinel.exists() and SENTINEL not in sys.modules


def test_a_teacher_file_of_distillation_runs_no_base_code(tmp_path, sentinel):
    from agents.distill import _teacher

    path = copy_model(tmp_path)
    edit_meta(path, base=f"{SENTINEL}:boom", base_params={})
    with pytest.raises(ModelLoadError, match="never as 'module:attr'"):
        _teacher(str(path), triangle())
    assert not sentinel.exists()


def test_module_attr_stays_available_where_the_user_types_it(sentinel):
    # Typed by the user, a module of their own is theirs to run.
    with pytest.raises(TypeError, match="no act_batch"):
        load_controller(f"{SENTINEL}:boom", triangle())
    assert sentinel.read_text() == "called"


@pytest.mark.parametrize(
    "params, match",
    [
        ({"cmd": "touch x"}, "declares no parameter\\(s\\) \\['cmd'\\]"),
        ({"k": "0.2"}, "k = '0.2' of controller 'vector_field' does not fit"),
        ({"k": True}, "k = True"),
        ({"k": float("nan")}, "k = nan"),
        ({"d": [0.2]}, "parameter: JSON number, string, bool or null"),
    ],
)
def test_base_parameters_are_checked_against_the_declared_ones(tmp_path, params, match):
    path = copy_model(tmp_path)
    edit_meta(path, base_params=params)
    with pytest.raises(ModelLoadError, match=match):
        LearnedController(triangle(), path)


def test_declared_base_parameters_still_build_the_base(tmp_path):
    path = copy_model(tmp_path)
    edit_meta(path, base_params={"k": 0.3, "d": None})
    controller = LearnedController(triangle(), path)
    assert controller.base.law_params.k == 0.3
    check_params("khatib", {"variant": "printed", "scale_to_task": False})
    with pytest.raises(ValueError, match="variant = 'other'"):
        check_params("khatib", {"variant": "other"})


def test_a_base_that_loads_its_own_file_is_refused_not_recursed(tmp_path):
    path = copy_model(tmp_path)
    edit_meta(path, base="residual_ppo", base_params={"model": str(path)})
    with pytest.raises(ModelLoadError, match="more than 4 deep"):
        LearnedController(triangle(), path)


# ------------------------------------------------------- the schema, field by field
def test_fields_outside_the_schema_are_refused(tmp_path):
    path = copy_model(tmp_path)
    edit_meta(path, hook="agents.train:main")
    with pytest.raises(ModelLoadError, match="has fields \\['hook'\\]"):
        LearnedController(triangle(), path)


def test_a_list_of_tasks_is_a_model_load_error(tmp_path):
    path = copy_model(tmp_path, ("square", "ppo"))
    assert "tasks" in json.loads(path.with_suffix(".json").read_text())
    edit_meta(path, tasks=[{"dt": 0.01}])
    env = formation_env.vector_env(1, scenario="square")
    with pytest.raises(ModelLoadError, match="tasks = "):
        LearnedController(env, path)


def test_deeply_nested_metadata_is_a_model_load_error(tmp_path):
    path = copy_model(tmp_path)
    path.with_suffix(".json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModelLoadError, match="cannot read model metadata"):
        load_model(path)


def test_every_shipped_metadata_fits_the_schema():
    for path in pretrained().values():
        meta = read_metadata(path)
        assert set(meta) <= set(SCHEMA)


def test_metadata_outside_the_schema_is_never_written(tmp_path):
    path = copy_model(tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    target = tmp_path / "other.zip"
    with pytest.raises(ModelLoadError, match="residual_scale = -0.5"):
        write_metadata(target, dict(meta, residual_scale=-0.5))
    assert not target.with_suffix(".json").exists()
    write_metadata(target, meta)
    assert read_metadata(target) == meta


# ------------------------------------------------------- 9. --init-from is checked
def _fresh_model(tmp_path, scenario, algo):
    from agents.residual import make_base
    from agents.train import build_model, make_config
    from agents.vec_env import FormationVecEnv

    cfg = make_config(
        scenario,
        algo,
        out=str(tmp_path),
        num_teams=2,
        n_steps=8,
        batch_size=16,
        progress_bar=False,
        tensorboard=False,
    )
    task = formation_env.vector_env(1, scenario=scenario).task
    base = make_base(task) if algo == "residual_ppo" else None
    env = FormationVecEnv(
        2, base=base, residual_scale=cfg.residual_scale, scenario=scenario
    )
    return cfg, build_model(cfg, env)


def _weights(model):
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("scale", [-0.5, 0, "0.5", True, float("inf")])
def test_init_from_refuses_a_bad_residual_scale(tmp_path, scale):
    from agents.train import _load_init_weights

    cfg, model = _fresh_model(tmp_path, "triangle", "residual_ppo")
    path = copy_model(tmp_path)
    before = _weights(model)
    edit_meta(path, residual_scale=scale)
    with pytest.raises(ModelLoadError, match="--init-from: .*residual_scale"):
        _load_init_weights(model, path, cfg)
    for key, value in model.policy.state_dict().items():
        torch.testing.assert_close(value, before[key])
    edit_meta(path, residual_scale=0.25)  # a valid other scale: loaded, rescaled
    _load_init_weights(model, path, cfg)
    saved, _ = load_model(path)
    factor = 0.25 / cfg.residual_scale
    torch.testing.assert_close(
        model.policy.action_net.bias, saved.policy.action_net.bias * factor
    )


def test_init_from_refuses_nan_weights(tmp_path):
    from agents.train import _load_init_weights

    cfg, model = _fresh_model(tmp_path, "pair", "ppo")
    path = copy_model(tmp_path, ("pair", "ppo"))
    with zipfile.ZipFile(path) as archive:
        state = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    state["action_net.weight"][0, 0] = float("nan")
    buffer = io.BytesIO()
    torch.save(state, buffer)
    rewrite_zip(path, "policy.pth", buffer.getvalue())
    before = _weights(model)
    with pytest.raises(ModelLoadError, match="--init-from: .*NaN or inf weights"):
        _load_init_weights(model, path, cfg)
    assert all(torch.isfinite(v).all() for v in model.policy.state_dict().values())
    for key, value in model.policy.state_dict().items():
        torch.testing.assert_close(value, before[key])


# ------------------------------------------- 10. shapes before anything is built
@pytest.fixture
def builds(monkeypatch):
    """Counts ``ActorCriticPolicy`` constructions (each one still runs as usual)."""
    original = policies.ActorCriticPolicy.__init__
    count = {"n": 0}

    def counting(self, *args, **kwargs):
        count["n"] += 1
        original(self, *args, **kwargs)

    monkeypatch.setattr(policies.ActorCriticPolicy, "__init__", counting)
    return count


def _set_net_arch(path, net_arch):
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    data["policy_kwargs"]["net_arch"] = repr(net_arch)
    rewrite_zip(path, "data", json.dumps(data).encode())


@pytest.mark.parametrize(
    "net_arch, match",
    [
        ({"pi": [6000, 6000], "vf": [64, 64]}, "not at most 16 layers of 1 to 4096"),
        ({"pi": [128, 64], "vf": [64, 64]}, "policy_net.0.bias has shape"),
        ({"pi": [64], "vf": [64, 64]}, "policy_net.2.bias has shape"),
    ],
)
def test_a_network_that_does_not_fit_its_weights_is_never_built(
    tmp_path, builds, net_arch, match
):
    path = copy_model(tmp_path, ("pair", "ppo"))
    _set_net_arch(path, net_arch)
    with pytest.raises(ModelLoadError, match=match):
        load_model(path)
    assert builds["n"] == 0
    load_model(pretrained()[("pair", "ppo")])
    assert builds["n"] == 1


def test_weights_of_another_shape_are_refused_before_building(tmp_path, builds):
    path = copy_model(tmp_path, ("pair", "ppo"))
    with zipfile.ZipFile(path) as archive:
        state = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    state["mlp_extractor.value_net.2.weight"] = torch.zeros(64, 65)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    rewrite_zip(path, "policy.pth", buffer.getvalue())
    with pytest.raises(ModelLoadError, match="value_net.2.weight has shape"):
        load_model(path)
    assert builds["n"] == 0


def test_a_zip_member_larger_than_its_bound_is_never_read(tmp_path, monkeypatch, builds):
    from agents import controller

    path = copy_model(tmp_path, ("pair", "ppo"))
    monkeypatch.setitem(controller.MAX_MEMBER_BYTES, "policy.pth", 1_000)
    with pytest.raises(ModelLoadError, match="policy.pth unpacks to \\d+ bytes"):
        load_model(path)
    assert builds["n"] == 0


# ----------------------------------------------------------------- 14. small ones
def test_a_full_observation_model_on_a_k_nearest_env_names_the_layout():
    env = formation_env.vector_env(
        1, scenario="triangle", observation="k_nearest", k_neighbours=2
    )
    with pytest.raises(ModelLoadError) as caught:
        LearnedController(env, pretrained()[("triangle", "ppo")])
    message = str(caught.value)
    assert "this env has 3" not in message
    assert "observation is k_nearest" in message
    assert "drop observation='k_nearest'" in message


def test_distill_from_takes_a_model_path_without_its_suffix(tmp_path):
    from agents.distill import _teacher, teacher_file

    path = copy_model(tmp_path, ("pair", "ppo"))
    stem = str(path.with_suffix(""))
    assert teacher_file(stem) == path and teacher_file(str(path)) == path
    assert teacher_file("residual_ppo") is None
    teacher = _teacher(stem, formation_env.vector_env(1, scenario="pair"))
    assert isinstance(teacher, LearnedController)


# ----------------------------------------------- 11. one lookup for the benchmark
def test_the_benchmark_accepts_shield_of_any_installed_controller():
    for name in ("shield:khatib", "shield:vector_field", "shield:cbf"):
        assert resolve(name, load=False) is None
    with pytest.raises(ValueError, match="cannot import 'shielf'"):
        resolve("shielf:khatib", load=False)
    with pytest.raises(ValueError, match="names nothing after the colon"):
        resolve("shield:", load=False)


# ------------------------------------------------------------- property: any JSON
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats()
    | st.text(max_size=12)
    | st.sampled_from([f"{SENTINEL}:boom", "vector_field", "residual_ppo"]),
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
FIELDS = sorted(read_metadata(pretrained()[("triangle", "residual_ppo")]))


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@example(changes={"base": f"{SENTINEL}:boom", "base_params": {"cmd": "x"}})
@given(
    changes=st.dictionaries(
        st.sampled_from([*FIELDS, "hook"]), JSON, min_size=1, max_size=4
    )
)
def test_any_json_in_any_field_loads_or_is_a_model_load_error(
    tmp_path, sentinel, changes
):
    path = copy_model(tmp_path)
    edit_meta(path, **changes)
    try:
        controller = LearnedController(triangle(), path)
    except ModelLoadError:
        pass
    else:
        obs, _ = triangle().reset(seed=0)
        assert np.isfinite(controller.act_batch(obs)).all()
    assert not sentinel.exists() and SENTINEL not in sys.modules
