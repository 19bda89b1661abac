"""A step on more than one thread: dynamics, finite check and task in one launch.

With ``num_threads > 1`` a step used to launch three loops over the environments:
the dynamics model's ``prange`` kernel, the serial finite check and the task's
``prange`` kernel. Each launch hands its environments to the pool's threads anew,
so the state one thread had just written was read by the other from its cache
(the serial check read all of it), and two threads ran a step at 8192 teams of 3
no faster than one. Here each environment's dynamics, check and task run in the
same iteration of one ``prange`` loop, on one thread, with its data in that
thread's cache. Timed alone (``benchmarks/speed.py --sections c`` times whole
steps): at 8192 x 3 the three launches take 2.8 ms on two threads and this one
1.9 ms, against 4.4 ms for the serial kernels on one.

The same per-environment functions run in the same order on the same arrays, so
the results are the same bits (``tests/formation_env/test_threads.py``). Only the
built-in dynamics models run here (a registered model's own kernel runs
as before, with the save and restore that guards user code).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numba import njit, prange

from formation_env._threads import PARALLEL_LOCK
from formation_env.dynamics import point, unicycle, unicycle_accel
from formation_env.fused import _DYNAMICS
from formation_env.kernel import _task_env, nonfinite_robot

__all__ = ["ParallelStepMixin", "step_code"]


@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def _step(
    dyn, active, actions, poses, extra, rs, delay, noise, params, obs_noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out, bad
):  # fmt: skip  # pragma: no cover - compiled
    # dyn: the model's code in formation_env.fused (one kernel for the three models,
    # as env_step there; the branch is the same for every environment).
    for b in prange(poses.shape[0]):
        if active[b]:
            if dyn == 0:
                unicycle.advance_env(b, actions, poses, rs, delay, noise, params)
            elif dyn == 1:
                point.advance_env(b, actions, poses, rs, delay, noise, params)
            else:
                unicycle_accel.advance_env(
                    b, actions, poses, extra, rs, delay, noise, params
                )
            bad[b] = nonfinite_robot(b, poses, extra, rs)
            if bad[b] < 0:
                _task_env(b, False, actions, poses, rs, obs_noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out)  # fmt: skip


def step_code(serial_dynamics: Any) -> int | None:
    """The code of a dynamics model for the fused ``prange`` step, or ``None``.

    Args:
        serial_dynamics: the model's serial kernel (``Dynamics.kernel(False)``).

    Returns:
        Its code in :data:`formation_env.fused._DYNAMICS` (a built-in model), else
        ``None``: a registered model's own kernel runs as before.
    """
    return _DYNAMICS.get(serial_dynamics)


class ParallelStepMixin:
    """:meth:`_fused_step` for :class:`~formation_env.core.FormationCore`."""

    def _fused_step(
        self, active: np.ndarray, arr: np.ndarray, noise: np.ndarray
    ) -> bool:
        """Dynamics, finite check and task in one ``prange`` launch, where it applies.

        It applies with more than one thread, a built-in dynamics model and no other
        Python thread in a ``prange`` kernel (:mod:`formation_env.parallel_step`);
        returns whether it ran. The observation noise is drawn before the launch,
        after the actuation noise, as the separate kernels draw it.
        """
        code = self._step_code
        if not self._parallel or code is None:
            return False
        if not PARALLEL_LOCK.acquire(blocking=False):
            return False
        try:
            obs_noise = self._draws(active, 3) if self._noisy_obs else self._no_noise
            fresh = self._outputs()
            obs, env_out, agent_out, rewards = fresh
            self._bad[:] = -1
            numba.set_num_threads(self.num_threads)
            _step(
                code,
                active, arr, self.poses, self.extra, self._rs, self._delay, noise, self._dyn_params,
                obs_noise, self._geom, self._obstacles, self._task_params, self._template, self.t,
                self._acc, self._ring, obs, rewards, env_out, agent_out, self._bad,
            )  # fmt: skip
        finally:
            PARALLEL_LOCK.release()
        hit = np.flatnonzero(self._bad >= 0)
        if hit.size:
            self._spare = fresh  # the outputs stay those of the last step
            b = int(hit[0])
            self._refuse_nonfinite(b * self.n_agents + int(self._bad[b]))
        self._obs, self._env_out, self._agent_out, self._rewards = fresh
        return True
