"""Many steps in one compiled call: a controller's kernel and the env's step, fused.

A batch of small teams spends most of a Python step in Python: at 32 triangles a
``step()`` is about 130 us, of which the compiled kernels are about 15. A controller
whose law is compiled can instead run the loop itself, in compiled code::

    for s in range(max_steps):
        the law writes every running environment's actions
        code, bad = env_step(env)          # this module: dynamics, checks, task
        if code != CONTINUE: stop

and hand back to Python only when an episode ends, when the law wants Python to
take a step (see ``LAW_FALLBACK``), or after ``max_steps``.
:meth:`CompiledStepsMixin.compiled_step` runs such a loop on a core and returns what
:meth:`~formation_env.core.FormationCore.step` would have returned after the last
of those steps; :func:`formation_env.rollout.rollout` and
:func:`~formation_env.rollout.rollout_seeds` use it for every controller with a
``compiled_loop(env)`` (the analytic laws of ``baselines``).

The same per-environment kernels run as in ``step()``, in the same order, on the
same arrays, so the episodes are the same to the last bit
(``tests/formation_env/test_fused.py`` compares the records of both paths). The
fused path applies only where ``step()`` would run nothing but those kernels: a
built-in dynamics model, no user metrics or task hooks, no noise, continuous
actions, ``autoreset=False``, one thread (:meth:`CompiledStepsMixin.compiled_reason`).

The loop's contract, for a controller's author: ``loop(max_steps, law, env)`` is an
``njit`` function that returns ``(steps, code, bad)``; ``law`` is the controller's
own tuple and ``env`` the tuple :meth:`CompiledStepsMixin.compiled_step` passes (its
fields at the ``E_*`` indices). Each iteration writes float64 actions (the float32
values ``act_batch`` would return) into ``env[E_ACTIONS]`` for every environment
with ``env[E_ACTIVE][b]``, then calls :func:`env_step` and stops unless it returns
``CONTINUE``; ``steps`` counts the :func:`env_step` calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from formation_env._columns import Columns
from formation_env.dynamics import point, unicycle, unicycle_accel
from formation_env.dynamics._common import R_ALPHA
from formation_env.kernel import (
    M_ERROR,
    M_MIN_DISTANCE,
    M_TERMINATED,
    M_TRUNCATED,
    SERIAL,
    first_nonfinite,
    task_serial,
)

__all__ = [
    "CONTINUE",
    "ENDED",
    "BAD_STATE",
    "LAW_FALLBACK",
    "CompiledStepsMixin",
    "env_step",
    "trace_buffers",
]

CONTINUE = 0
"""Every running episode goes on."""
ENDED = 1
"""At least one episode ended on the last step."""
BAD_STATE = 2
"""The dynamics made a state non-finite (``bad`` = ``b * n + i``); ``step()`` raises."""
LAW_FALLBACK = 3
"""The law wants Python to take this step (before any of it ran): its actions are
not finite (``step()`` then refuses them), or a row needs code that is not compiled
(the CBF filter's rare full QP)."""

_DYNAMICS = {
    unicycle.advance_serial: 0,
    point.advance_serial: 1,
    unicycle_accel.advance_serial: 2,
}
"""The built-in models' serial kernels and their codes in :func:`env_step`."""

_e = Columns()
E_ACTIVE = _e()  # (B,) bool: the running environments
E_ACTIONS = _e()  # (B, n, 2) float64: written by the law each step
E_POSES = _e()
E_EXTRA = _e()
E_RS = _e()
E_DELAY = _e()
E_NOISE = _e()  # actuation draws: always empty on this path
E_DYN_PARAMS = _e()
E_DYN = _e()  # int: the model's code (_DYNAMICS)
E_OBS_NOISE = _e()  # observation draws: always empty on this path
E_GEOM = _e()
E_OBST = _e()
E_TP = _e()
E_TEMPLATE = _e()
E_T = _e()
E_ACC = _e()
E_RING = _e()
E_OBS = _e()  # (B, n, obs_dim) float32: the observations, updated each step
E_REWARDS = _e()
E_ENV_OUT = _e()
E_AGENT_OUT = _e()
E_TRACE = _e()  # the trace samples the loop writes (trace_buffers; slot -1: none)


@njit(**SERIAL)
def env_step(env):  # pragma: no cover - compiled
    """One ``step()`` of the running environments, with the actions in ``env``.

    The dynamics kernel, the finite check and the task kernel, as
    :meth:`FormationCore._advance` runs them.

    Returns:
        ``(code, bad)``: ``CONTINUE``, ``ENDED`` or ``BAD_STATE`` (then ``bad`` is the
        first non-finite robot ``b * n + i``, else -1).
    """
    active, actions, poses, extra, rs, delay, noise, params, dyn = env[:9]
    if dyn == 0:
        unicycle.advance_serial(active, actions, poses, extra, rs, delay, noise, params)
    elif dyn == 1:
        point.advance_serial(active, actions, poses, extra, rs, delay, noise, params)
    else:
        unicycle_accel.advance_serial(
            active, actions, poses, extra, rs, delay, noise, params
        )
    bad = first_nonfinite(active, poses, extra, rs)
    if bad >= 0:
        return BAD_STATE, bad
    env_out = env[E_ENV_OUT]
    task_serial(
        active, False, actions, poses, rs, env[E_OBS_NOISE], env[E_GEOM], env[E_OBST],
        env[E_TP], env[E_TEMPLATE], env[E_T], env[E_ACC], env[E_RING], env[E_OBS],
        env[E_REWARDS], env_out, env[E_AGENT_OUT],
    )  # fmt: skip
    _trace_samples(active, env[E_T], poses, rs, env_out, env[E_TRACE])
    for b in range(active.shape[0]):
        if active[b] and (
            env_out[b, M_TERMINATED] != 0.0 or env_out[b, M_TRUNCATED] != 0.0
        ):
            return ENDED, -1
    return CONTINUE, -1


@njit(**SERIAL)
def _trace_samples(active, t, poses, rs, env_out, trace):  # pragma: no cover - compiled
    """A sample of each traced running environment due one (``t % stride == 0``).

    The instant a Python step's trace takes (:mod:`formation_env.trace`): the poses
    (the state's columns: 3, or 2 for point robots), the front points, the formation
    error and the least distance, copied bit for bit. An episode that ended on this
    step is left to Python, which samples every ending. A full slot takes nothing
    more (the caller sizes the call so that none fills; no write past the buffers).
    """
    slot, stride, counts, times, pose_buf, front_buf, err_buf, mind_buf = trace
    for b in range(active.shape[0]):
        k = slot[b]
        if k < 0 or not active[b] or t[b] % stride != 0:
            continue
        if env_out[b, M_TERMINATED] != 0.0 or env_out[b, M_TRUNCATED] != 0.0:
            continue
        c = counts[k]
        if c >= times.shape[1]:
            continue
        times[k, c] = t[b]
        for i in range(poses.shape[1]):
            for j in range(pose_buf.shape[3]):
                pose_buf[k, c, i, j] = poses[b, i, j]
            front_buf[k, c, i, 0] = rs[b, i, R_ALPHA]
            front_buf[k, c, i, 1] = rs[b, i, R_ALPHA + 1]
        err_buf[k, c] = env_out[b, M_ERROR]
        mind_buf[k, c] = env_out[b, M_MIN_DISTANCE]
        counts[k] = c + 1


def _check_trace(trace: Any, num_envs: int, n: int, pose_dim: int) -> None:
    """Refuse ``trace`` unless it is :func:`trace_buffers`' for this core.

    The compiled loop writes through the slots without bounds checks: a tuple of
    other shapes would write outside its buffers.
    """
    fix = f"make it with trace_buffers({num_envs}, {n}, {pose_dim}, slots, capacity, stride)"
    ok = isinstance(trace, tuple) and len(trace) == 8
    if ok:
        slot, stride, counts, times, poses, front, error, least = trace
        arrays = (slot, counts, times, poses, front, error, least)
        ok = all(isinstance(a, np.ndarray) for a in arrays)
    if ok:
        slots, capacity = times.shape if times.ndim == 2 else (-1, -1)
        ok = (
            slot.shape == (num_envs,) and slot.dtype == np.int64
            and counts.shape == (slots,) and times.dtype == np.int64
            and poses.shape == (slots, capacity, n, pose_dim)
            and front.shape == (slots, capacity, n, 2)
            and error.shape == least.shape == (slots, capacity)
            and int(slot.max(initial=-1)) < slots
            and int(counts.max(initial=0)) <= capacity
            and isinstance(stride, (int, np.integer)) and stride >= 1
        )  # fmt: skip
    if not ok:
        raise ValueError(f"trace is not a trace buffer of this core; {fix}")


def trace_buffers(
    num_envs: int, n: int, pose_dim: int, slots: int, capacity: int, stride: int
) -> tuple:
    """Empty buffers for :func:`env_step`'s trace samples (``E_TRACE``).

    Args:
        num_envs: environments of the core (``B``).
        n: robots per environment.
        pose_dim: pose columns kept (3, or 2 for point robots).
        slots: traced environments at most (their slots ``0 .. slots - 1``).
        capacity: samples per slot and loop call.
        stride: steps between samples [steps].

    Returns:
        ``(slot, stride, counts, times, poses, front_points, error, min_distance)``;
        ``slot[b] = -1`` for every environment (set the traced ones' slots).

    Raises:
        ValueError: a size that is not an integer >= 1, or ``pose_dim`` not 2 or 3.
    """
    sizes = {"num_envs": num_envs, "n": n, "slots": slots, "capacity": capacity,
             "stride": stride}  # fmt: skip
    for name, value in sizes.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, np.integer))
            or value < 1
        ):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if pose_dim not in (2, 3):
        raise ValueError(
            f"pose_dim must be 3 (unicycles) or 2 (point robots), got {pose_dim!r}"
        )
    return (
        np.full(num_envs, -1, np.int64),
        np.int64(stride),
        np.zeros(slots, np.int64),
        np.zeros((slots, capacity), np.int64),
        np.zeros((slots, capacity, n, pose_dim)),
        np.zeros((slots, capacity, n, 2)),
        np.zeros((slots, capacity)),
        np.zeros((slots, capacity)),
    )


class CompiledStepsMixin:
    """:meth:`compiled_step` for :class:`~formation_env.core.FormationCore`."""

    def compiled_reason(self) -> str | None:
        """Why a compiled loop cannot stand in for ``step()`` here, or ``None``."""
        if self._guarded or any(self._hook_wants):
            return "user code runs in the step (a dynamics model, hooks or metrics)"
        if self._noisy_act or self._noisy_obs:
            return "noise is drawn from Python generators"
        if not self.task.continuous_actions:
            return "discrete actions"
        if self._autoreset.mode.value != "Disabled":
            return "autoreset"
        if self._parallel:
            return "more than one thread"
        if self._dyn_kernels[0] not in _DYNAMICS:
            return "a dynamics model without a code in formation_env.fused"
        return None

    def compiled_step(
        self, loop: Any, law: Any, max_steps: int, trace: tuple | None = None
    ) -> tuple[int, tuple | None]:
        """Up to ``max_steps`` steps of a compiled controller loop (module docstring).

        Args:
            loop: the controller's ``njit`` loop.
            law: its tuple of arrays and constants.
            max_steps: steps at most (>= 1).
            trace: :func:`trace_buffers` to write the traced environments' samples
                into, or ``None``. The caller sets their ``counts`` to 0 and sizes
                ``max_steps`` so that no slot fills (:class:`formation_env.trace.Trace`
                does both).

        Returns:
            ``(steps, result)``: the steps taken and what :meth:`step` returned after
            the last one, or ``(0, None)`` when the loop stopped before its first
            step (``LAW_FALLBACK``): then take that step with :meth:`step`.

        Raises:
            ValueError: ``max_steps`` is not an integer >= 1, or ``trace`` is not
                :func:`trace_buffers` of this core's sizes.
            RuntimeError: as :meth:`step` (no reset, every environment finished), or
                :meth:`compiled_reason` is not ``None``.
            NonFiniteStateError: as :meth:`step`.
        """
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)):
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        reason = self.compiled_reason()
        if reason is not None:
            raise RuntimeError(f"no compiled loop here: {reason}; use step()")
        if trace is not None:
            _check_trace(trace, self.num_envs, self.n_agents, self._pose_dim())
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        active = ~self.done
        if not active.any():
            raise RuntimeError(
                "every environment has finished its episode; call reset() to start new ones"
            )
        previous = (self._obs, self._env_out, self._agent_out, self._rewards)
        fresh = self._outputs()
        for now, before in zip(fresh, previous, strict=True):
            now[...] = before  # frozen environments keep their last outputs
        self._obs, self._env_out, self._agent_out, self._rewards = fresh
        self._spare = previous
        if getattr(self, "_loop_actions", None) is None:
            self._loop_actions = np.zeros((self.num_envs, self.n_agents, 2))
        if trace is None:
            if getattr(self, "_no_trace", None) is None:
                self._no_trace = trace_buffers(
                    self.num_envs, self.n_agents, self._pose_dim(), 1, 1, 1
                )
            trace = self._no_trace
        steps, code, bad = loop(int(max_steps), law, self._loop_env(active, trace))
        if code == BAD_STATE:
            self._refuse_nonfinite(bad)
        if steps == 0:
            return 0, None
        return steps, self._public(self._loop_result(active))

    def _pose_dim(self) -> int:
        """The state's columns per robot (:meth:`state`): 2 for point robots, else 3."""
        return 2 if self._point else self.poses.shape[-1]

    def _loop_env(self, active: np.ndarray, trace: tuple) -> tuple:
        """The ``env`` tuple of the loop (``E_*`` order)."""
        return (
            active, self._loop_actions, self.poses, self.extra, self._rs, self._delay,
            self._no_noise, self._dyn_params, _DYNAMICS[self._dyn_kernels[0]],
            self._no_noise, self._geom, self._obstacles, self._task_params,
            self._template, self.t, self._acc, self._ring, self._obs, self._rewards,
            self._env_out, self._agent_out, trace,
        )  # fmt: skip

    def _loop_result(self, active: np.ndarray) -> Any:
        """The last step's result, as :meth:`FormationCore._advance` ends a step."""
        rewards = self._rewards
        rewards[~active] = 0.0
        done = self._env_out[:, M_TERMINATED : M_TRUNCATED + 1] != 0.0
        terminated, truncated = done[:, 0].copy(), done[:, 1].copy()
        truncated &= ~terminated
        return self._end_episodes(rewards, terminated, truncated, None)
