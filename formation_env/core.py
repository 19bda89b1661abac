"""The batched core: one compiled physics for every shell.

:class:`FormationCore` holds ``num_envs`` independent teams as arrays
``(num_envs, n, ...)`` and steps them together. The PettingZoo, AEC and Gymnasium
shells are this core with ``num_envs = 1``; ``formation_env.vector_env`` is the core
itself. Environment ``b`` of a core reset with ``seed = s`` draws from its own
generator seeded ``s + b``, so it follows exactly the trajectory of ``parallel_env``
reset with ``seed = s + b`` under the same actions: every environment runs the same
compiled per-environment code, whatever the batch size or thread count.

One step, for all environments at once:

1. validate the actions (before anything changes, so a rejected step changes nothing);
2. the dynamics model's kernel (``formation_env.dynamics``): clip, action -> command
   (``A^-1(theta) u`` for front-point actions, eq. 22), delay, limits, noise,
   integration;
3. the task kernel (``formation_env.kernel``): front points, pairwise distances,
   errors and collisions (docs/environment.md, "Metrics"), rewards, terminations,
   episode accumulators and the observation write;
4. the task's hooks and the registry's user metrics, if any (numpy);
5. finished environments reset as the autoreset mode says
   (:class:`formation_env.autoreset.Autoreset`).

The resets live in :mod:`formation_env.core_reset`, the guarded path of user code in
:mod:`formation_env.core_guard` and the step's arrays in
:mod:`formation_env.core_result`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numba
import numpy as np
from gymnasium.utils import seeding

import formation_env._threads as _threads
import formation_env.kernel as kernel
import formation_env.parallel_step as parallel_step
from formation_env.actions import to_continuous
from formation_env.autoreset import Autoreset, AutoresetMode
from formation_env.config import EnvConfig, build_task, check_actions, make_config
from formation_env.core_guard import GuardMixin, NonFiniteStateError, builtin_hooks
from formation_env.core_reset import START_ROOM_DRAWS, START_ROOM_MIN, ResetMixin
from formation_env.core_result import ResultsMixin, StepResult
from formation_env.dynamics import get_dynamics
from formation_env.dynamics._common import R_ALPHA, R_APPLIED, R_COS, R_SIZE, R_U
from formation_env.dynamics.base import is_builtin
from formation_env.episode import EpisodeStats
from formation_env.fused import CompiledStepsMixin
from formation_env.hooks import StepView, overrides, task_hooks
from formation_env.metrics import SUCCESS_TOLERANCE, VIOLATION_RATIO, user_metrics
from formation_env.parallel_step import ParallelStepMixin
from formation_env.schema import AGENT_INFO_KEYS, STEP_INFO_KEYS
from formation_env.task import TaskInfo

__all__ = [
    "FormationCore",
    "NonFiniteStateError",
    "StepResult",
    "EPISODE_KEYS",
    "STEP_INFO_KEYS",
    "AGENT_INFO_KEYS",
    "START_ROOM_DRAWS",
    "START_ROOM_MIN",
]

from formation_env.metrics import BUILTIN_NAMES as EPISODE_KEYS  # noqa: E402

_PARALLEL_LOCK = _threads.PARALLEL_LOCK


class FormationCore(
    ResetMixin, GuardMixin, ResultsMixin, CompiledStepsMixin, ParallelStepMixin
):
    """``num_envs`` formation-control tasks stepped together by compiled kernels.

    Args:
        num_envs: number of independent environments ``B``.
        config: a validated :class:`~formation_env.config.EnvConfig` (or ``None`` to
            build one from ``kwargs``).
        autoreset: when finished environments start their next episode: true (the
            default) or ``"SameStep"`` resets them inside the step that ends them
            (see :meth:`step`); ``"NextStep"`` on the step after, which ignores
            their action and reports their first instant with reward 0 and both
            flags false; false or ``"Disabled"`` freezes them until the next
            :meth:`reset` (``formation_env.autoreset``).
        num_threads: numba threads over environments (1, the default, suits
            training beside torch; more pays from about a thousand environments).
        **kwargs: environment keyword arguments (see ``EnvConfig``).
    """

    def __init__(
        self,
        num_envs: int,
        config: EnvConfig | None = None,
        autoreset: bool | str | AutoresetMode = True,
        num_threads: int = 1,
        **kwargs: Any,
    ) -> None:
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if (
            isinstance(num_threads, bool)
            or not isinstance(num_threads, (int, np.integer))
            or num_threads < 1
        ):
            raise ValueError(
                f"num_threads must be an integer >= 1, got {num_threads!r}"
            )
        self.config = config if config is not None else make_config(**kwargs)
        task, self.scenario = build_task(self.config)
        self.hooks = task_hooks(
            getattr(self.scenario, "hooks", None), self.config, task
        )
        self._hook_wants = [
            overrides(self.hooks, k) for k in ("observe", "rewards", "terminations")
        ]
        if overrides(self.hooks, "observation_fields"):
            fields = self.hooks.observation_fields(task)
            task = dataclasses.replace(
                task, obs_fields=tuple((k, tuple(v)) for k, v in fields.items())
            )
        self.task: TaskInfo = task
        self.num_envs = int(num_envs)
        self._autoreset = Autoreset(autoreset, num_envs)
        self.autoreset = self._autoreset.mode is AutoresetMode.SAME_STEP
        """Whether finished environments reset in the step that ends them."""
        self.num_threads = int(num_threads)
        self.n_agents = task.n_agents
        self.layout = task.layout
        self.obs_dim = task.obs_dim
        self.max_cycles = task.max_cycles
        self.dynamics = get_dynamics(task.dynamics)
        self._point = self.dynamics.point
        self._dyn_params = self.dynamics.params(task, self.config)
        self._task_params = kernel.task_params(
            task, self.config, VIOLATION_RATIO, SUCCESS_TOLERANCE, self.layout
        )
        self._user = user_metrics()
        self.info_keys = STEP_INFO_KEYS + tuple(m.name for m in self._user)
        """The team's keys of an instant in the infos: the schema's, then the user
        metrics' (fixed when the core is made)."""
        self._guarded = bool(self._user) or not (
            is_builtin(self.dynamics) and builtin_hooks(self.hooks)
        )
        self._build_constants()
        self._check_start_room()
        self._allocate()
        self.episodes = EpisodeStats(self)
        self._rngs: list[np.random.Generator] | None = None
        self._seeds: list[int | None] = [None] * self.num_envs
        self._needs_reset = True
        self._spare: tuple[np.ndarray, ...] | None = None
        # The last final_obs and the rows written into it (all else zeros).
        self._final_spare: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ set-up
    def _build_constants(self) -> None:
        """Formation constants and the observation template read by the kernel."""
        task, n = self.task, self.n_agents
        others = self.layout.others()
        rows = np.arange(n)[:, None]
        desired = task.formation.desired_relative()
        self._desired = desired[rows, others]  # (n, n-1, 2) c_ij of each slot
        self._mask = task.formation.adjacency[rows, others].astype(np.float64)
        geom = np.zeros((n, n, 3))
        geom[:, : n - 1, :2] = self._desired
        geom[:, : n - 1, 2] = self._mask
        if task.goal is not None:  # slot n - 1: the goal slot g_i (kernel docstring)
            geom[:, n - 1, :2] = np.asarray(task.goal) + task.formation.offsets
            geom[:, n - 1, 2] = 1.0
        self._geom = geom
        self._obstacles = np.array(task.obstacles, dtype=np.float64).reshape(-1, 3)
        sl = self.layout.slices
        template = np.zeros((n, self.obs_dim), dtype=np.float32)
        if task.observe_others:
            template[:, sl["desired_relative_positions"]] = self._desired.reshape(n, -1)
            template[:, sl["neighbour_mask"]] = self._mask
        template[:, sl["min_distance"]] = task.d
        if self._point:
            template[:, sl["heading"]] = (1.0, 0.0)
            if task.observe_others:
                template[:, sl["relative_headings"]] = np.tile((1.0, 0.0), n - 1)
        self._template = template
        self._noisy_obs = (
            self.config.position_noise > 0 or self.config.heading_noise > 0
        )
        self._noisy_act = self.config.actuation_noise > 0
        self._window = max(1, int(math.ceil(0.1 * self.max_cycles)))
        self._no_noise = np.zeros((0, 0, 0))
        self._no_actions = np.zeros((self.num_envs, n, 2))
        self._action_buffer = np.zeros((self.num_envs, n, 2))
        self._select_kernels()

    def _allocate(self) -> None:
        B, n = self.num_envs, self.n_agents
        self.poses = np.zeros((B, n, 3))
        self.extra = np.zeros((B, n, len(self.dynamics.extra_state)))
        self.t = np.zeros(B, dtype=np.int64)
        self.done = np.zeros(B, dtype=bool)
        # Per-robot state shared by the kernels (columns R_* of dynamics._common).
        self._rs = np.zeros((B, n, R_SIZE))
        self._rs[..., R_COS] = 1.0
        self._delay = np.zeros((B, self.config.command_delay, n, 2))
        self._acc = np.zeros((B, kernel.A_SIZE))
        self._ring = np.zeros((B, self._window, 2))
        self._obs = np.zeros((B, n, self.obs_dim), dtype=np.float32)
        self._env_out = np.zeros((B, kernel.M_SIZE))
        self._agent_out = np.zeros((B, n, 4))
        self._user_step = {m.name: np.zeros(B) for m in self._user}
        self._rewards = np.zeros((B, n))
        self._all = np.ones(B, dtype=bool)

    @property
    def rngs(self) -> list[np.random.Generator]:
        """The per-environment generators (created on first use)."""
        if self._rngs is None:
            self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        return self._rngs

    def state(self) -> np.ndarray:
        """Copy of the true poses ``(num_envs, n, 3)`` [m, m, rad] (``(.., 2)`` for points)."""
        return self.poses[..., :2].copy() if self._point else self.poses.copy()

    @property
    def front_points(self) -> np.ndarray:
        """The current front points ``(num_envs, n, 2)`` [m] (do not modify)."""
        return self._rs[..., R_ALPHA : R_ALPHA + 2]

    @property
    def applied(self) -> dict[str, np.ndarray]:
        """The commands of the last step, per robot (copies), for rollouts and plots.

        ``u`` the commanded front-point velocity [m/s] ``(B, n, 2)``; ``v_omega`` the
        applied ``[v, omega]`` [m/s, rad/s] (``[vx, vy]`` for point robots); ``wheels``
        the applied ``[right, left]`` wheel speeds [rad/s] (NaN for point robots).
        """
        rs = self._rs
        return {
            "u": rs[..., R_U : R_U + 2].copy(),
            "v_omega": rs[..., R_APPLIED : R_APPLIED + 2].copy(),
            "wheels": rs[..., R_APPLIED + 2 : R_APPLIED + 4].copy(),
        }

    def _select_kernels(self) -> None:
        """The serial kernels, and the ``prange`` ones for batches.

        One thread runs the serial kernels (compiled without reference counting,
        they are as fast as the ``prange`` bodies, and under the ``workqueue``
        threading layer a ``prange`` launch would hand the work to a worker thread);
        more threads run the ``prange`` ones (:func:`formation_env._threads.use_prange`).
        Both kinds give the same bits.
        """
        if self.num_threads > 1:
            available = numba.config.NUMBA_NUM_THREADS
            if self.num_threads > available:
                raise ValueError(
                    f"num_threads = {self.num_threads} exceeds numba's {available} "
                    f"threads; pass at most {available} (or set NUMBA_NUM_THREADS)"
                )
        self._parallel = _threads.use_prange(self.num_envs, self.num_threads)
        self._task_kernels = (kernel.task_serial, kernel.task_parallel)
        self._dyn_kernels = (self.dynamics.kernel(False), self.dynamics.kernel(True))
        # Built-in models on more threads: one launch a step (formation_env.parallel_step).
        self._step_code = parallel_step.step_code(self._dyn_kernels[0])
        self._bad = np.full(self.num_envs, -1, dtype=np.int64)

    def _call(self, kernels: tuple[Any, Any], *args: Any) -> None:
        """Run a kernel: the ``prange`` one if it applies, else the serial one.

        The ``prange`` one runs only while no other Python thread is in one: numba's
        default threading layer must not be entered concurrently.
        """
        if self._parallel and _PARALLEL_LOCK.acquire(blocking=False):
            try:
                # numba's thread count belongs to the calling thread: set it per call.
                numba.set_num_threads(self.num_threads)
                kernels[1](*args)
            finally:
                _PARALLEL_LOCK.release()
        else:
            kernels[0](*args)

    # ------------------------------------------------------------------ step
    def validate_actions(self, actions: Any) -> np.ndarray:
        """Check an action array without changing anything; return it as float64.

        Raises:
            ValueError: wrong shape, complex or non-numeric values, or NaN/inf
                (naming the environment and robot).
        """
        if not self.task.continuous_actions:
            return to_continuous(actions, self.num_envs, self.n_agents)
        if self._convert_in_place(actions):
            # float32 actions (Gymnasium's Box, every controller here) into one float64
            # buffer: a fresh array per step cost two-thread cores up to 1.3 ms a
            # step at 8192 x 3 (its first touch inside the prange kernels).
            np.copyto(self._action_buffer, actions)
            actions = self._action_buffer
        arr = check_actions(actions, self.num_envs, self.n_agents)
        if not arr.flags.c_contiguous:
            arr = np.ascontiguousarray(arr)
        return arr

    def _convert_in_place(self, actions: Any) -> bool:
        """Whether ``actions`` may be converted into the reused float64 buffer.

        Only float32 arrays of the batch's shape, and only where no user code sees
        the actions of a step (hooks and metrics could keep them).
        """
        return (
            type(actions) is np.ndarray
            and actions.dtype == np.float32
            and actions.shape == self._action_buffer.shape
            and not self._guarded
            and not any(self._hook_wants)
        )

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every running environment by one sample period ``dt``.

        Args:
            actions: ``(num_envs, n, 2)`` normalised actions; values outside
                ``[-1, 1]`` are clipped. Actions of frozen environments (finished,
                with ``autoreset=False``) are ignored.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` with shapes
            ``(num_envs, n, obs_dim)``, ``(num_envs, n)``, ``(num_envs, n)``,
            ``(num_envs, n)`` and a dict of arrays. The arrays are fresh each step
            and not copied again. Terminations and truncations are shared by the
            whole team. ``infos["formation_episode"]`` (masked by
            ``infos["_formation_episode"]``) holds the metrics of the episodes that
            ended. With ``autoreset`` (same-step autoreset, as Gymnasium's
            ``AutoresetMode.SAME_STEP`` and SB3), a finished environment is reset
            inside this call: the returned observation is the first of its next
            episode, ``infos["final_obs"][b]`` holds the last one and
            ``infos["_final"][b]`` is true (the other infos are the ending
            instant's). With ``autoreset="NextStep"`` it is reset on the next call,
            which ignores its action and returns its first observation and instant,
            reward 0 and both flags false.

        Raises:
            RuntimeError: stepping before :meth:`reset`, or with every environment
                finished and ``autoreset=False``.
            ValueError: bad actions (nothing changes).
        """
        return self._public(self.step_result(actions))

    def step_result(self, actions: Any) -> StepResult:
        """:meth:`step` without building the infos dict (for the shells).

        Same effects as :meth:`step`; returns the arrays of the step as a
        :class:`StepResult` (per-team terminations, the kernel's metric arrays).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        return self._step_valid(self.validate_actions(actions))

    def step_checked(self, actions: np.ndarray) -> StepResult:
        """:meth:`step_result` for actions a shell has checked already (no second check).

        Args:
            actions: float64 ``(num_envs, n, 2)`` C-contiguous finite actions, or
                ``(num_envs, n)`` action indices with ``continuous_actions=False``
                (mapped to their actions here).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        if not self.task.continuous_actions:
            actions = to_continuous(actions, self.num_envs, self.n_agents)
        return self._step_valid(actions)

    def _step_valid(self, arr: np.ndarray) -> StepResult:
        """:meth:`step_result` for actions :meth:`validate_actions` returned."""
        due = self._autoreset.before_step()  # NextStep: these start over instead
        # np.count_nonzero, not .any(): 0.4 against 1.3-2.7 µs on a small array.
        full = np.count_nonzero(self.done) == 0
        active = self._all if full else ~self.done
        if not full and not active.any() and due is None:
            raise RuntimeError(
                "every environment has finished its episode; call reset() to start new ones"
            )
        # A step commits everything or nothing. Our own kernels and hooks cannot fail
        # once the actions are valid; user code (a registered dynamics model, task
        # hooks, metrics) can, so with it the state is saved first and put back.
        saved = self._save() if self._guarded else None
        try:
            if due is not None and due.all():
                return self._restart_all()
            result = self._advance(arr, active, full, due)
        except BaseException:
            if saved is not None:
                self._restore(saved)
            raise
        return result

    def _advance(
        self, arr: np.ndarray, active: np.ndarray, full: bool, due: np.ndarray | None
    ) -> StepResult:
        """The body of :meth:`step` once the actions are valid."""
        noise = (
            self._draws(active, self.dynamics.noise_width)
            if self._noisy_act
            else self._no_noise
        )
        previous = (self._obs, self._env_out, self._agent_out, self._rewards)
        if not self._fused_step(active, arr, noise):
            self._call(
                self._dyn_kernels,
                active, arr, self.poses, self.extra, self._rs, self._delay, noise, self._dyn_params,
            )  # fmt: skip
            bad = kernel.first_nonfinite(active, self.poses, self.extra, self._rs)
            if bad >= 0:
                self._refuse_nonfinite(bad)
            self._obs, self._env_out, self._agent_out, self._rewards = self._outputs()
            self._run_task(active, False, arr)
        rewards = self._rewards
        if not full:
            # Frozen environments keep their last observation and metrics.
            frozen = ~active
            self._obs[frozen] = previous[0][frozen]
            self._env_out[frozen] = previous[1][frozen]
            self._agent_out[frozen] = previous[2][frozen]
            rewards[frozen] = 0.0
        self._spare = previous
        # Column by column: a compare over a (B, 2) slice costs numpy twice as much.
        terminated = self._env_out[:, kernel.M_TERMINATED] != 0.0
        truncated = self._env_out[:, kernel.M_TRUNCATED] != 0.0
        self._apply_hooks(active, arr, rewards, terminated)
        truncated &= ~terminated
        if due is not None:
            terminated &= ~due  # frozen last step, starting over now: no end again
            truncated &= ~due
        return self._end_episodes(rewards, terminated, truncated, due)

    def _outputs(self) -> tuple[np.ndarray, ...]:
        """This step's output arrays: observations, team and robot metrics, rewards.

        The arrays a step returns are the caller's until the step after next: the
        set handed out two steps ago is reused only if nothing holds it any more
        (not even a view), else the step gets fresh arrays. Writing into reused
        memory spares a large batch the page faults of fresh memory every step.
        """
        spare, self._spare = self._spare, None
        # Held only by the `spare` tuple, the loop variable and getrefcount's argument.
        if spare is not None and all(sys.getrefcount(a) <= 3 for a in spare):
            return spare
        shape = (self.num_envs, self.n_agents)
        return (
            np.empty_like(self._obs),
            np.empty_like(self._env_out),
            np.empty_like(self._agent_out),
            np.empty(shape),
        )

    def _draws(self, active: np.ndarray, width: int) -> np.ndarray:
        """Standard normal draws ``(B, n, width)`` from each active environment's generator."""
        out = np.zeros((self.num_envs, self.n_agents, width))
        rngs = self.rngs
        for b in np.flatnonzero(active):
            out[b] = rngs[b].standard_normal((self.n_agents, width))
        return out

    def _run_task(
        self,
        active: np.ndarray,
        start: bool,
        actions: np.ndarray | None,
        serial: bool = False,
    ) -> None:
        """The task kernel over ``active`` (a start or a step); ``serial``: one thread."""
        noise = self._draws(active, 3) if self._noisy_obs else self._no_noise
        kernels = self._task_kernels
        self._call(
            (kernels[0], kernels[0]) if serial else kernels,
            active, start, self._no_actions if actions is None else actions, self.poses, self._rs,
            noise, self._geom, self._obstacles, self._task_params, self._template, self.t, self._acc, self._ring,
            self._obs, self._rewards, self._env_out, self._agent_out,
        )  # fmt: skip

    def _view(self, active: np.ndarray, actions: np.ndarray | None) -> StepView:
        return StepView(
            task=self.task, active=active, poses=self.poses,
            front_points=self._rs[..., R_ALPHA : R_ALPHA + 2], actions=actions,
            commands=self._rs[..., R_U : R_U + 2],
            applied=self._rs[..., R_APPLIED : R_APPLIED + 4],
            infos=self._step_infos, t=self.t,
        )  # fmt: skip

    def _apply_hooks(
        self, active: np.ndarray, actions: Any, rewards: Any, terminated: Any
    ) -> None:
        """User metrics and the task's hooks, for the environments ``active``."""
        hooks, wants = self.hooks, self._hook_wants
        if not self._user and not any(wants):
            return
        view = self._view(active, actions)
        for metric in self._user:
            self._user_step[metric.name] = self._user_values(metric, view)
        if self._user:
            self.episodes.user_step(active, self._user_step, actions is None)
        if wants[0]:
            fields = {
                name: self.layout.get(self._obs, name)
                for name, _ in self.task.obs_fields
            }
            hooks.observe(view, fields)
        if actions is not None and wants[1]:
            hooks.rewards(view, rewards)
        if actions is not None and wants[2]:
            hooks.terminations(view, terminated)

    def _end_episodes(
        self,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        due: np.ndarray | None,
    ) -> StepResult:
        """Episode ends and autoreset; the step's arrays, before any dict is built."""
        finished = terminated | truncated
        env_out, agent_out, t = self._env_out, self._agent_out, self.t
        user = dict(self._user_step) if self._user else None
        result = StepResult(
            self._obs, rewards, terminated, truncated, env_out, agent_out, t, user
        )
        ended = np.count_nonzero(finished) > 0  # as in _step_valid
        if ended:
            envs = np.flatnonzero(finished)
            result.episode = self.episodes.finish(envs)
            result.finished = finished
            self.done[envs] = True
        now = self._autoreset.after_step(finished, ended)  # SameStep: the finished
        if now is not None:
            restarted = np.flatnonzero(now)
            result.final_obs = self._final_obs(restarted)
            result.t = t.copy()  # the reset below zeroes the clocks of envs
            # Nothing outside holds this step's observations yet: the new episodes'
            # first ones go into them (the infos' arrays are copied, as handed out).
            self._restart(restarted, obs_in_place=True)
            result.obs = self._obs
        if due is not None:
            # NextStep: the environments that ended last step report their first
            # instant, reward 0 and both flags false. Nothing outside holds this
            # step's arrays yet, so the restart writes into them.
            self._restart(np.flatnonzero(due), handed_out=False)
            result.obs, result.env_out, result.agent_out = (
                self._obs,
                self._env_out,
                self._agent_out,
            )
            result.user = dict(self._user_step) if self._user else None
            rewards[due] = 0.0
        return result

    def _restart_all(self) -> StepResult:
        """NextStep with every environment due: they all start over, no physics."""
        self._restart(np.arange(self.num_envs))
        self._autoreset.cleared(None)
        result = self.current_result()
        result.rewards = np.zeros((self.num_envs, self.n_agents))
        return result

    @property
    def observations(self) -> np.ndarray:
        """Copy of the current observations ``(num_envs, n, obs_dim)``."""
        return self._obs.copy()

    def seeds(self) -> list[int | None]:
        """The seed each environment was last seeded with (``None`` if unseeded)."""
        return list(self._seeds)
