"""Dynamics models own their parameters: checked ``Params`` dataclasses, packed for the
kernels, and models found by entry point."""

from __future__ import annotations

import dataclasses
import math
import sys
import textwrap

import numpy as np
import pytest

import formation_env
from formation_env.config import EnvConfig, build_task, make_config
from formation_env.dynamics import ENTRY_POINT_GROUP, Dynamics, get_dynamics
from formation_env.dynamics.base import _MODELS, register_dynamics
from formation_env.dynamics.params import Params, param, param_fields
from formation_env.dynamics.point import P_NOISE, P_UMAX, Point, PointParams
from formation_env.dynamics.unicycle import (
    P_FP,
    P_INT,
    P_LIM,
    P_OMAX,
    P_VMAX,
    Unicycle,
    UnicycleParams,
)
from formation_env.dynamics.unicycle_accel import (
    DEFAULT_WHEEL_ACCEL_MAX,
    P_ACCEL,
    UnicycleAccel,
    UnicycleAccelParams,
)

BUILTIN = {"point": Point, "unicycle": Unicycle, "unicycle_accel": UnicycleAccel}


def _packed(**kwargs):
    cfg = make_config(**kwargs)
    task, _ = build_task(cfg)
    return get_dynamics(cfg.dynamics).params(task, cfg)


# --------------------------------------------------------------- packing
def test_the_unicycle_vector_is_the_positional_one_the_kernel_reads():
    r, axle, w_max, u_max, ell = 0.022, 0.0712, 10.5, 0.1, 0.028
    expected = [
        0.01, u_max, ell, w_max * r, 2.0 * r * w_max / axle, r, axle, w_max,
        0.0, 0.0, 1.0, 0.0,
    ]  # fmt: skip
    assert _packed().tolist() == expected
    # Unicycle actions: no front-point flag, and the wheel limit can bind.
    packed = _packed(action_type="unicycle", integrator="rk4", actuation_noise=0.1)
    assert packed[P_FP] == 0.0 and packed[P_LIM] == 1.0 and packed[P_INT] == 2.0
    # A low wheel limit binds front-point actions too.
    assert _packed(wheel_speed_max=3.0)[P_LIM] == 1.0


def test_the_accel_vector_is_the_unicycles_then_the_limit():
    base = _packed(dynamics="unicycle", wheel_radius=0.03)
    accel = _packed(dynamics="unicycle_accel", wheel_radius=0.03)
    assert P_ACCEL == len(base) == 12
    assert accel[:P_ACCEL].tolist() == base.tolist()
    assert accel[P_ACCEL] == DEFAULT_WHEEL_ACCEL_MAX
    assert _packed(dynamics="unicycle_accel", wheel_accel_max=5.0)[P_ACCEL] == 5.0
    inf = _packed(dynamics="unicycle_accel", wheel_accel_max=float("inf"))
    assert inf[P_ACCEL] == math.inf


def test_the_point_vector():
    packed = _packed(dynamics="point", u_max=0.3, actuation_noise=0.2, dt=0.02)
    assert packed.tolist() == [0.02, 0.3, 0.2]
    assert packed[P_UMAX] == 0.3 and packed[P_NOISE] == 0.2


def test_pack_is_the_model_params_and_the_task_reports_the_same_speeds():
    cfg = make_config(action_type="unicycle", wheel_speed_max=4.0)
    task, _ = build_task(cfg)
    params = UnicycleParams.from_config(cfg)
    packed = params.pack(dt=cfg.dt, action_type="unicycle", integrator="exact")
    assert packed.tolist() == Unicycle().params(task, cfg).tolist()
    assert (task.v_max, task.omega_max) == (params.v_max, params.omega_max)
    assert packed[P_VMAX] == params.v_max and packed[P_OMAX] == params.omega_max


# --------------------------------------------------------------- fields and checks
@pytest.mark.parametrize("model", sorted(BUILTIN))
def test_every_field_has_a_unit_and_bounds_and_the_config_uses_its_default(model):
    cls = BUILTIN[model].Params
    rows = cls.describe()
    assert [row["name"] for row in rows] == list(param_fields(cls))
    defaults = EnvConfig()
    for row in rows:
        assert row["unit"] and row["high"] > row["low"] == 0.0, row
        # Every field is an env kwarg whose default is the model's (None: the model's).
        assert getattr(defaults, row["name"]) in (row["default"], None), row
    assert cls() == cls.from_config(defaults)


def _bad_values(f: dataclasses.Field) -> list:
    meta = f.metadata
    bad = [-1.0, float("nan"), 10 * meta["high"], "0.1", True, None, 1 + 0j]
    if meta["positive"]:
        bad.append(0.0)
    if not meta["inf"]:
        bad.append(float("inf"))
    return bad


@pytest.mark.parametrize("model", sorted(BUILTIN))
def test_each_field_refuses_bad_values_naming_the_value_bound_and_unit(model):
    cls = BUILTIN[model].Params
    for name, f in param_fields(cls).items():
        unit = "" if f.metadata["unit"] == "-" else f" {f.metadata['unit']}"
        for value in _bad_values(f):
            with pytest.raises(ValueError, match=rf"^{name} must be") as error:
                cls(**{name: value})
            message = str(error.value)
            assert repr(value) in message, message
            if isinstance(value, float):
                assert f"at most {f.metadata['high']:g}{unit}" in message
        top = cls(**{name: f.metadata["high"]})  # the bound itself is allowed
        assert getattr(top, name) == f.metadata["high"]
        assert type(getattr(cls(**{name: np.float32(0.5)}), name)) is float


def test_params_are_frozen_and_infinity_only_where_declared():
    params = UnicycleAccelParams(wheel_accel_max=float("inf"))
    assert params.wheel_accel_max == math.inf
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.u_max = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="wheel_speed_max must be positive"):
        UnicycleParams(wheel_speed_max=float("inf"))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            dict(dynamics="unicycle_accel", wheel_accel_max=0),
            "at most 1e\\+06 rad/s\\^2",
        ),
        (dict(dynamics="unicycle_accel", wheel_accel_max="inf"), "not a string"),
        (
            dict(dynamics="point", ell=-1),
            "ell must be positive and finite, at most 1000 m",
        ),
        (dict(u_max=1e4), "u_max must be positive and finite, at most 1000 m/s"),
        (dict(wheel_speed_max=0), "at most 1000 rad/s"),
        (dict(actuation_noise=-0.1), "actuation_noise must be >= 0 and finite"),
        (dict(axle_length=None), "axle_length must be a real number"),
    ],
)
def test_env_kwargs_are_checked_by_the_models_fields(kwargs, match):
    with pytest.raises(ValueError, match=match):
        formation_env.parallel_env(**kwargs)


def test_a_kwarg_of_the_model_is_stored_as_a_float():
    cfg = make_config(dynamics="unicycle_accel", wheel_accel_max=np.int64(7), u_max=1)
    assert type(cfg.wheel_accel_max) is float and type(cfg.u_max) is float
    assert (
        make_config(dynamics="unicycle_accel", wheel_accel_max=None).wheel_accel_max
        is None
    )


# --------------------------------------------------------------- models with Params
@dataclasses.dataclass(frozen=True)
class _ScaledParams(PointParams):
    gain: float = param(0.5, unit="-", high=1.0, doc="speed scale")

    def pack(self, *, dt, action_type, integrator):
        return np.array([dt, self.u_max * self.gain, 0.0])


class _Scaled(Point):
    """Point robots at ``gain`` times the speed: a Params class and no params()."""

    name = "test_scaled_point"
    Params = _ScaledParams


def test_a_model_with_a_params_class_needs_no_params_method():
    register_dynamics(_Scaled)
    try:
        env = formation_env.vector_env(1, n_agents=2, dynamics=_Scaled.name)
        assert env._dyn_params.tolist() == [0.01, 0.05, 0.0]
        env.reset(seed=0, options={"initial_state": [[0.0, 0.0], [0.5, 0.0]]})
        env.step(np.array([[[1.0, 0.0], [0.0, 0.0]]]))
        assert env.poses[0, 0, 0] == pytest.approx(0.01 * 0.05, abs=1e-15)
    finally:
        _MODELS.pop(_Scaled.name, None)


def test_register_refuses_a_params_that_is_no_params_class_or_does_not_pack():
    class NotParams(Point):
        name = "test_not_params"
        Params = dict  # type: ignore[assignment]

    class NoPack(Dynamics):
        name = "test_no_pack"
        Params = Params  # the base: no pack

        def kernel(self, parallel):
            return None

    before = dict(_MODELS)
    with pytest.raises(TypeError, match="Params must be a subclass"):
        register_dynamics(NotParams)
    with pytest.raises(TypeError, match=r"must implement \['params'\]"):
        register_dynamics(NoPack)
    assert _MODELS == before


# --------------------------------------------------------------- entry points
_PLUGIN = '''
import numpy as np
from numba import njit

from formation_env.dynamics._common import clip_unit, store
from formation_env.dynamics.point import Point


@njit(cache=False)
def kernel(active, actions, poses, extra, rs, delay, noise, params):
    for b in range(poses.shape[0]):
        if active[b]:
            for i in range(poses.shape[1]):
                ux = 2.0 * clip_unit(actions[b, i, 0]) * params[1]
                uy = 2.0 * clip_unit(actions[b, i, 1]) * params[1]
                poses[b, i, 0] += params[0] * ux
                poses[b, i, 1] += params[0] * uy
                store(b, i, rs, 1.0, 0.0, ux, uy, ux, uy, np.nan, np.nan)


class Doubled(Point):
    """Point robots at twice the speed (not registered on import)."""

    name = "{name}"

    def kernel(self, parallel):
        return kernel
'''


def _install(tmp_path, monkeypatch, module, entries):
    dist = tmp_path / f"{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n"
    )
    lines = "".join(f"{name} = {value}\n" for name, value in entries.items())
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{lines}")
    monkeypatch.syspath_prepend(str(tmp_path))


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    module = "test_dyn_plugin"
    (tmp_path / f"{module}.py").write_text(
        textwrap.dedent(_PLUGIN).replace("{name}", "doubled_point")
    )
    _install(
        tmp_path,
        monkeypatch,
        module,
        {
            "doubled_point": f"{module}:Doubled",
            "misnamed_point": f"{module}:Doubled",
            "broken_point": "test_dyn_missing_module:Model",
        },
    )
    yield "doubled_point"
    for name in ("doubled_point", "misnamed_point", "broken_point"):
        _MODELS.pop(name, None)
    sys.modules.pop(module, None)


def test_an_installed_entry_point_is_a_dynamics_model_in_every_shell(plugin):
    assert plugin in formation_env.dynamics_models() and plugin not in _MODELS
    env = formation_env.parallel_env(n_agents=2, dynamics=plugin, max_cycles=5)
    assert _MODELS[plugin].__module__ == "test_dyn_plugin"
    env.reset(seed=0)
    gym = formation_env.vector_env(1, n_agents=2, dynamics=plugin)
    gym.reset(seed=0, options={"initial_state": [[0.0, 0.0], [0.5, 0.0]]})
    gym.step(np.array([[[1.0, 0.0], [0.0, 0.0]]]))
    assert gym.poses[0, 0, 0] == pytest.approx(2 * 0.01 * 0.1, abs=1e-15)


def test_a_bad_entry_point_is_refused_naming_it(plugin):
    with pytest.raises(ValueError, match="'misnamed_point'.*called 'doubled_point'"):
        formation_env.parallel_env(n_agents=2, dynamics="misnamed_point")
    with pytest.raises(ValueError, match="broken_point.*failed to load.*uninstall"):
        formation_env.parallel_env(n_agents=2, dynamics="broken_point")
    assert "misnamed_point" not in _MODELS and "broken_point" not in _MODELS
    with pytest.raises(ValueError, match="dynamics must be one of.*doubled_point"):
        formation_env.parallel_env(n_agents=2, dynamics="hovercraft")


def test_the_built_in_entry_points_name_the_registered_classes():
    tomllib = pytest.importorskip("tomllib")
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    project = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    group = project["project"]["entry-points"][ENTRY_POINT_GROUP]
    assert set(group) == set(BUILTIN)
    for name, value in group.items():
        module, attr = value.split(":")
        cls = getattr(sys.modules[module], attr)
        assert cls is BUILTIN[name] is _MODELS[name] and cls.name == name
