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
5. finished environments reset themselves (``autoreset``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
from typing import Any

import numba
import numpy as np
from gymnasium import logger
from gymnasium.utils import seeding

import formation_env._threads as _threads
import formation_env.kernel as kernel
from formation_env.actions import to_continuous
from formation_env.config import (
    EnvConfig,
    build_task,
    check_actions,
    check_initial_state,
    make_config,
    validate_seed,
)
from formation_env.dynamics import get_dynamics
from formation_env.dynamics.base import is_builtin
from formation_env.dynamics._common import R_ALPHA, R_APPLIED, R_COS, R_SIN, R_SIZE, R_U
from formation_env.episode import EpisodeStats
from formation_env.hooks import CompositeHooks, StepView, overrides, task_hooks
from formation_env.metrics import SUCCESS_TOLERANCE, VIOLATION_RATIO, user_metrics
from formation_env.obstacles import START_TRIES, first_overlap
from formation_env.scenarios import random_start
from formation_env.schema import (
    AGENT_INFO_KEYS,
    STEP_INFO_KEYS,
    agent_lists,
    agent_rows,
    team_arrays,
    team_numbers,
)
from formation_env.task import TaskInfo

__all__ = [
    "FormationCore",
    "NonFiniteStateError",
    "StepResult",
    "EPISODE_KEYS",
    "STEP_INFO_KEYS",
    "AGENT_INFO_KEYS",
]

from formation_env.metrics import BUILTIN_NAMES as EPISODE_KEYS  # noqa: E402

START_ROOM_DRAWS = 256
"""Trial starts drawn at construction to check that obstacles leave room for starts."""
START_ROOM_MIN = 0.1
"""Least clear fraction of random starts an env with obstacles is built with."""

PARALLEL_MIN_ENVS = 8
"""Batches of this many environments or more run the ``prange`` kernels."""
_PARALLEL_LOCK = threading.Lock()
"""Held while a ``prange`` kernel runs: another Python thread runs the serial one."""

_RESET_OPTIONS = ("initial_state", "spawn_radius", "reset_mask")
_QUIET_OPTIONS = ("options",)
"""Ignored without a warning: PettingZoo's API tests pass ``{"options": 1}`` only to
check that ``reset`` takes options; any other unknown key (a typo) is warned about."""

class NonFiniteStateError(FloatingPointError):
    """A step made the state NaN or inf; the message names the source."""


def _builtin_hooks(hooks: Any) -> bool:
    """Whether every part of a task's hooks is this package's own code."""
    if hooks is None:
        return True
    parts = hooks.parts if isinstance(hooks, CompositeHooks) else [hooks]
    return all(type(p).__module__.startswith("formation_env.") for p in parts)


@dataclasses.dataclass
class StepResult:
    """The arrays of one step, before any info dict is built.

    Attributes:
        obs: ``(B, n, obs_dim)`` float32 observations (after any autoreset).
        rewards: ``(B, n)`` rewards.
        terminated: ``(B,)`` team terminations.
        truncated: ``(B,)`` team truncations.
        env_out: ``(B, M_SIZE)`` team metrics of the instant (``kernel.M_*``).
        agent_out: ``(B, n, 4)`` per-robot error, nearest distance, collision, depth.
        t: ``(B,)`` steps of the episodes at this instant.
        user: the registry's user-metric values of the instant, or ``None``.
        episode: metrics of the episodes that ended (``(B,)`` arrays), or ``None``.
        finished: ``(B,)`` mask of the episodes that ended, or ``None``.
        final_obs: the last observations before an autoreset, or ``None``.
    """

    obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    env_out: np.ndarray
    agent_out: np.ndarray
    t: np.ndarray
    user: dict | None = None
    episode: dict | None = None
    finished: np.ndarray | None = None
    final_obs: np.ndarray | None = None

    def team(self, b: int, dt: float) -> dict[str, Any]:
        """Environment ``b``'s metrics of the instant as Python numbers.

        ``STEP_INFO_KEYS`` and the user metrics; ``dt`` [s] gives ``time_s``.
        """
        out = team_numbers(self.env_out[b].tolist(), int(self.t[b]), dt)
        if self.user:
            out.update({k: float(v[b]) for k, v in self.user.items()})
        return out

    def agents(self, b: int) -> dict[str, list]:
        """Environment ``b``'s per-robot quantities: ``AGENT_INFO_KEYS`` -> lists."""
        return agent_lists(self.agent_out[b].T.tolist())

    def robots(self, b: int) -> list[dict[str, Any]]:
        """Environment ``b``'s per-robot quantities, one dict per robot."""
        return agent_rows(self.agent_out[b].tolist())


class FormationCore:
    """``num_envs`` formation-control tasks stepped together by compiled kernels.

    Args:
        num_envs: number of independent environments ``B``.
        config: a validated :class:`~formation_env.config.EnvConfig` (or ``None`` to
            build one from ``kwargs``).
        autoreset: reset finished environments inside :meth:`step` (same-step
            autoreset, see :meth:`step`); when false, a finished environment stays
            frozen until the next :meth:`reset`.
        num_threads: numba threads over environments (1, the default, suits
            training beside torch; more pays from about a thousand environments).
        **kwargs: environment keyword arguments (see ``EnvConfig``).
    """

    def __init__(
        self,
        num_envs: int,
        config: EnvConfig | None = None,
        autoreset: bool = True,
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
        self.autoreset = bool(autoreset)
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
        self._guarded = bool(self._user) or not (
            is_builtin(self.dynamics) and _builtin_hooks(self.hooks)
        )
        self._build_constants()
        self._check_start_room()
        self._allocate()
        self.episodes = EpisodeStats(self)
        self._rngs: list[np.random.Generator] | None = None
        self._seeds: list[int | None] = [None] * self.num_envs
        self._needs_reset = True
        self._step_only = False
        self._spare: tuple[np.ndarray, ...] | None = None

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

        numba compiles the ``prange`` kernels better even on one thread (measured
        1.6x to 1.9x faster at 8192 teams of 3), but under the ``workqueue``
        threading layer (``formation_env._threads``) each launch hands the work to a
        worker thread; :func:`~formation_env._threads.use_prange` says when that
        pays. Both kinds give the same bits.
        """
        if self.num_threads > 1:
            available = numba.config.NUMBA_NUM_THREADS
            if self.num_threads > available:
                raise ValueError(
                    f"num_threads = {self.num_threads} exceeds numba's {available} "
                    f"threads; pass at most {available} (or set NUMBA_NUM_THREADS)"
                )
        self._parallel = _threads.use_prange(
            self.num_envs, self.n_agents, self.num_threads, PARALLEL_MIN_ENVS
        )
        self._task_kernels = (kernel.task_serial, kernel.task_parallel)
        self._dyn_kernels = (self.dynamics.kernel(False), self.dynamics.kernel(True))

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

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        seed: int | list[int] | None = None,
        options: dict | None = None,
        rngs: list[np.random.Generator] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes in every environment (or in the masked ones).

        Args:
            seed: ``None`` (continue each environment's generator), an integer ``s``
                (environment ``b`` gets seed ``s + b``) or one seed per environment.
                With a ``reset_mask``, only the masked environments are reseeded.
            options: ``{"initial_state": poses}`` places robots exactly, with poses
                ``(n, 3)`` ``[x, y, theta]`` [m, m, rad] (``(n, 2)`` for point robots),
                or one per environment ``(num_envs, n, 3)``; ``{"spawn_radius": r}``
                overrides the start disc [m]; ``{"reset_mask": mask}`` (``(num_envs,)``
                bool) resets only the environments where ``mask`` is true, leaving the
                others exactly as they are.
            rngs: generators to use instead of seeding (one per environment); the
                Gymnasium shell passes its own ``np_random``.

        Returns:
            observations ``(num_envs, n, obs_dim)`` float32 and infos (arrays).

        Raises:
            ValueError, TypeError: bad options or seeds; nothing changes then.
        """
        initial, spawn_radius, mask = self._parse_options(options)
        new_rngs, new_seeds = self._parse_rngs(seed, rngs, mask)
        envs = np.flatnonzero(mask)
        generators = new_rngs if new_rngs is not None else self.rngs
        # Start sampling draws from the generators and may still fail (a start disc
        # too small): keep their states, so that a refused reset changes nothing.
        saved = [generators[b].bit_generator.state for b in envs]
        try:
            starts = self._sample_starts(envs, initial, spawn_radius, generators)
        except Exception:
            for b, state in zip(envs, saved, strict=True):
                generators[b].bit_generator.state = state
            raise
        # Everything that can fail has run: commit.
        if new_rngs is not None:
            self._rngs = new_rngs
            for b in envs:
                self._seeds[b] = new_seeds[b]
        self._begin(envs, starts)
        self._needs_reset = False
        return self._obs, self._step_infos()

    def _parse_rngs(
        self, seed: Any, rngs: Any, mask: np.ndarray
    ) -> tuple[list[np.random.Generator] | None, list[int | None]]:
        """New generators (or ``None`` to keep the current ones); nothing is changed."""
        if rngs is not None:
            if len(rngs) != self.num_envs:
                raise ValueError(f"need {self.num_envs} generators, got {len(rngs)}")
            return list(rngs), list(self._seeds)
        if seed is None:
            return None, list(self._seeds)
        seeds = self._parse_seed(seed)
        current = self._rngs if self._rngs is not None else [None] * self.num_envs
        out, used_seeds = list(current), list(self._seeds)
        for b in np.flatnonzero(mask):
            out[b], used_seeds[b] = seeding.np_random(seeds[b])
        for b in range(self.num_envs):
            if out[b] is None:
                out[b] = seeding.np_random(None)[0]
        return out, used_seeds

    def _parse_seed(self, seed: Any) -> list[int]:
        return validate_seed(seed, self.num_envs)

    def _parse_options(
        self, options: dict | None
    ) -> tuple[np.ndarray | None, float | None, np.ndarray]:
        if options is None:
            return None, None, self._all
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(_RESET_OPTIONS) - set(_QUIET_OPTIONS)
        if unknown:
            # A warning, not an error: PettingZoo's API test passes arbitrary options
            # and Gymnasium envs conventionally ignore keys they do not know.
            logger.warn(
                f"ignoring unknown reset option(s) {sorted(unknown)}; this env reads {list(_RESET_OPTIONS)}"
            )
        spawn_radius = options.get("spawn_radius")
        if spawn_radius is not None:
            if (
                isinstance(spawn_radius, bool)
                or not isinstance(spawn_radius, (int, float, np.integer, np.floating))
                or not (math.isfinite(spawn_radius) and spawn_radius > 0)
            ):
                raise ValueError(
                    f"spawn_radius must be a finite number > 0 [m], got {spawn_radius!r}"
                )
            spawn_radius = float(spawn_radius)
        mask = self._parse_mask(options.get("reset_mask"))
        initial = options.get("initial_state")
        if initial is None:
            return None, spawn_radius, mask
        return self._parse_initial(initial), spawn_radius, mask

    def _parse_mask(self, mask: Any) -> np.ndarray:
        if mask is None:
            return self._all
        arr = np.asarray(mask)
        if arr.shape != (self.num_envs,) or arr.dtype != bool:
            raise ValueError(
                f"reset_mask must be a bool array of shape ({self.num_envs},), got {arr.dtype} {arr.shape}"
            )
        if not arr.any():
            raise ValueError(
                "reset_mask selects no environment; set at least one entry to True"
            )
        if self._needs_reset and not arr.all():
            raise RuntimeError(
                "the first reset() must reset every environment; drop reset_mask"
            )
        return arr.copy()

    def _parse_initial(self, initial: Any) -> np.ndarray:
        poses = check_initial_state(
            initial,
            self.num_envs,
            self.n_agents,
            self._point,
            2.0 * self.task.body_radius,
        )
        for b in range(self.num_envs if len(self._obstacles) else 0):
            hit = first_overlap(poses[b, :, :2], self._obstacles, self.task.body_radius)
            if hit is not None:
                i, k, gap = hit
                raise ValueError(
                    f"initial_state places robot_{i} (environment {b}) {gap:.4g} m from "
                    f"the centre of obstacle {k} {list(self.task.obstacles[k])}: its "
                    f"body overlaps the disc; move the robot"
                )
        return poses

    def _sample_starts(
        self,
        envs: np.ndarray,
        initial: np.ndarray | None,
        spawn_radius: float | None,
        rngs: list,
    ) -> np.ndarray:
        """Start poses ``(len(envs), n, 3)`` of the environments to reset."""
        task = self.task
        if spawn_radius is None:
            spawn_radius = self.config.spawn_radius
        starts = np.empty((len(envs), self.n_agents, 3))
        custom = overrides(self.hooks, "start")
        for row, b in enumerate(envs):
            if initial is not None:
                starts[row] = initial[b]
                continue
            # Random starts are drawn again until no body touches an obstacle.
            for _ in range(START_TRIES if len(self._obstacles) else 1):
                poses = self._draw_start(rngs[b], custom, spawn_radius)
                clear = first_overlap(
                    np.asarray(poses)[:, :2], self._obstacles, task.body_radius
                )
                if clear is None:
                    break
            else:
                raise ValueError(
                    f"no start clear of the obstacles in {START_TRIES} draws; move the "
                    f"obstacles off the start disc or pass another spawn_radius"
                )
            starts[row] = poses
        if self._point:
            starts[..., 2] = 0.0
        return starts

    def _draw_start(self, rng: Any, custom: bool, spawn_radius: Any) -> np.ndarray:
        """One environment's start poses ``(n, 3)`` from its hooks or scenario."""
        task = self.task
        poses = self.hooks.start(rng, task, spawn_radius) if custom else None
        if poses is not None:
            poses = self._check_hook_start(poses)
        elif self.scenario is not None:
            poses = self.scenario.sample_start(
                rng, task.formation, task.ell, spawn_radius
            )
        else:
            radius = spawn_radius or max(
                0.5, 2.0 * np.abs(task.formation.offsets).max()
            )
            poses = random_start(rng, task.formation, task.ell, radius)
        return poses

    def _check_hook_start(self, poses: Any) -> np.ndarray:
        """A hook's start poses, checked as ``initial_state`` is (finite, in range,
        no overlap), with an error that names the hook."""
        try:
            arr = np.asarray(poses)
            if self._point and arr.shape == (self.n_agents, 3):
                arr = arr[:, :2]
            return check_initial_state(
                arr, 1, self.n_agents, self._point, 2.0 * self.task.body_radius
            )[0]
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"the start hook {type(self.hooks).__qualname__}.start returned poses "
                f"that an initial_state would be refused for: {error}; fix the hook"
            ) from None

    def _check_start_room(self) -> None:
        """Refuse, at construction, obstacles that leave too little room for starts.

        A reset draws up to ``START_TRIES`` random team starts until one is clear of
        every disc. ``START_ROOM_DRAWS`` trial draws estimate the clear fraction
        ``p``; below ``START_ROOM_MIN`` a reset would fail with a probability of
        about ``(1 - p) ** START_TRIES`` (1e-9 at ``p = 0.1``), so the env is refused
        with the numbers instead of failing at random later.
        """
        if len(self._obstacles) == 0:
            return
        if self.scenario is not None and self.scenario.start == "fixed":
            return  # checked by build_task
        rng = np.random.default_rng(0)
        custom = overrides(self.hooks, "start")
        radius = self.config.spawn_radius
        clear = 0
        for _ in range(START_ROOM_DRAWS):
            poses = self._draw_start(rng, custom, radius)
            hit = first_overlap(poses[:, :2], self._obstacles, self.task.body_radius)
            clear += hit is None
        p = clear / START_ROOM_DRAWS
        if p < START_ROOM_MIN:
            failure = (1.0 - p) ** START_TRIES
            raise ValueError(
                f"the obstacles leave too little room for random starts: {clear} of "
                f"{START_ROOM_DRAWS} trial starts are clear of every disc (p = "
                f"{p:.3f}), so a reset would fail with probability {failure:.2g} "
                f"after {START_TRIES} draws; need p >= {START_ROOM_MIN}. Move or "
                f"shrink the obstacles near the start disc, or pass a larger "
                f"spawn_radius"
            )

    def _begin(self, envs: np.ndarray, starts: np.ndarray) -> None:
        """Put new episodes into ``envs`` and evaluate their first instant."""
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[envs] = True
        self.poses[envs] = starts
        self.extra[envs] = 0.0
        self._delay[envs] = 0.0
        self.done[envs] = False
        rs = self._rs
        if not self._point:
            rs[envs, :, R_COS] = np.cos(starts[..., 2])
            rs[envs, :, R_SIN] = np.sin(starts[..., 2])
        rs[envs, :, R_U : R_U + 2] = 0.0
        rs[envs, :, R_APPLIED : R_APPLIED + 4] = 0.0
        # Fresh output arrays: earlier ones may have been handed out.
        self._obs = self._obs.copy()
        self._env_out = self._env_out.copy()
        self._agent_out = self._agent_out.copy()
        self._run_task(mask, True, None)
        self.episodes.start(mask)
        self._apply_hooks(mask, None, None, None)

    # ------------------------------------------------------------------ step
    def validate_actions(self, actions: Any) -> np.ndarray:
        """Check an action array without changing anything; return it as float64.

        Raises:
            ValueError: wrong shape, complex or non-numeric values, or NaN/inf
                (naming the environment and robot).
        """
        if not self.task.continuous_actions:
            return to_continuous(actions, self.num_envs, self.n_agents)
        arr = check_actions(actions, self.num_envs, self.n_agents)
        if not arr.flags.c_contiguous:
            arr = np.ascontiguousarray(arr)
        return arr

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
            whole team. With ``autoreset`` (same-step autoreset, as Gymnasium's
            ``AutoresetMode.SAME_STEP`` and SB3), a finished environment is reset
            inside this call: the returned observation is the first of its next
            episode, ``infos["final_obs"][b]`` holds the last one, ``infos["_final"][b]``
            is true, and ``infos["formation_episode"]`` (masked by
            ``infos["_formation_episode"]``) holds the finished episode's metrics.

        Raises:
            RuntimeError: stepping before :meth:`reset`, or with every environment
                finished and ``autoreset=False``.
            ValueError: bad actions (nothing changes).
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        arr = self.validate_actions(actions)
        full = not self.done.any()
        active = self._all if full else ~self.done
        if not full and not active.any():
            raise RuntimeError(
                "every environment has finished its episode; call reset() to start new ones"
            )
        # A step commits everything or nothing. Our own kernels and hooks cannot fail
        # once the actions are valid; user code (a registered dynamics model, task
        # hooks, metrics) can, so with it the state is saved first and put back.
        saved = self._save() if self._guarded else None
        try:
            result = self._advance(arr, active, full)
        except BaseException:
            if saved is not None:
                self._restore(saved)
            raise
        return result if self._step_only else self._public(result)

    def _advance(self, arr: np.ndarray, active: np.ndarray, full: bool) -> StepResult:
        """The body of :meth:`step` once the actions are valid."""
        noise = (
            self._draws(active, self.dynamics.noise_width)
            if self._noisy_act
            else self._no_noise
        )
        self._call(
            self._dyn_kernels,
            active, arr, self.poses, self.extra, self._rs, self._delay, noise, self._dyn_params,
        )  # fmt: skip
        bad = kernel.first_nonfinite(active, self.poses, self.extra, self._rs)
        if bad >= 0:
            self._refuse_nonfinite(bad)
        previous = (self._obs, self._env_out, self._agent_out, self._rewards)
        self._obs, self._env_out, self._agent_out, rewards = self._outputs()
        self._rewards = rewards
        self._run_task(active, False, arr)
        if not full:
            # Frozen environments keep their last observation and metrics.
            frozen = ~active
            self._obs[frozen] = previous[0][frozen]
            self._env_out[frozen] = previous[1][frozen]
            self._agent_out[frozen] = previous[2][frozen]
            rewards[frozen] = 0.0
        self._spare = previous
        done = self._env_out[:, kernel.M_TERMINATED :] != 0.0
        terminated, truncated = done[:, 0], done[:, 1]
        self._apply_hooks(active, arr, rewards, terminated)
        truncated &= ~terminated
        return self._end_episodes(rewards, terminated, truncated)

    def _refuse_nonfinite(self, flat: int) -> None:
        """Raise for a state the dynamics model made NaN or inf (robot ``flat``)."""
        b, i = divmod(int(flat), self.n_agents)
        name = self.task.dynamics
        state = self.poses[b, i].tolist() + self.extra[b, i].tolist()
        if not self._guarded:
            # A built-in model cannot get here with finite actions and valid
            # parameters; if it ever does, the state is not trustworthy either way.
            self._needs_reset = True
        raise NonFiniteStateError(
            f"the dynamics model {name!r} ({type(self.dynamics).__qualname__}) made "
            f"the state of robot_{i} (environment {b}) non-finite: {state}; the step "
            f"was undone. Fix the model's kernel (it must keep poses finite)"
            + ("" if self._guarded else "; call reset() to go on")
        )

    def _save(self) -> tuple:
        """What a step may change, to undo it (see :meth:`step`)."""
        arrays = tuple(
            a.copy()
            for a in (
                self.poses, self.extra, self._rs, self._delay, self.t, self._acc,
                self._ring, self.done,
            )
        )  # fmt: skip
        user = {k: v.copy() for k, v in self.episodes._user_acc.items()}
        user_step = {k: v.copy() for k, v in self._user_step.items()}
        rngs = (
            None
            if self._rngs is None
            else [g.bit_generator.state for g in self._rngs]
        )
        refs = (self._obs, self._env_out, self._agent_out, self._rewards, self._spare)
        return arrays, user, user_step, rngs, refs, self._needs_reset

    def _restore(self, saved: tuple) -> None:
        """Put back what :meth:`_save` saved."""
        arrays, user, user_step, rngs, refs, needs_reset = saved
        targets = (
            self.poses, self.extra, self._rs, self._delay, self.t, self._acc,
            self._ring, self.done,
        )  # fmt: skip
        for target, value in zip(targets, arrays, strict=True):
            target[...] = value
        for k, v in user.items():
            self.episodes._user_acc[k][...] = v
        for k, v in user_step.items():
            self._user_step[k][...] = v
        if rngs is not None and self._rngs is not None:
            for g, state in zip(self._rngs, rngs, strict=True):
                g.bit_generator.state = state
        self._obs, self._env_out, self._agent_out, self._rewards, self._spare = refs
        self._needs_reset = needs_reset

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
        self, active: np.ndarray, start: bool, actions: np.ndarray | None
    ) -> None:
        """The task kernel over ``active`` (a start or a step)."""
        noise = self._draws(active, 3) if self._noisy_obs else self._no_noise
        self._call(
            self._task_kernels,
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
            metrics=self._step_infos(), t=self.t,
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

    def _user_values(self, metric: Any, view: StepView) -> np.ndarray:
        """A user metric's ``(num_envs,)`` values of the instant, checked."""
        try:
            values = np.asarray(metric.step(view), dtype=np.float64)
        except Exception as error:
            raise RuntimeError(
                f"metric {metric.name!r} failed ({type(error).__name__}: {error}); "
                f"the step was undone"
            ) from error
        if values.shape != (self.num_envs,) and values.size != self.num_envs:
            raise ValueError(
                f"metric {metric.name!r} returned shape {values.shape}; its step "
                f"function must return one value per environment, shape "
                f"({self.num_envs},); the step was undone"
            )
        return values.reshape(self.num_envs)

    def _end_episodes(
        self, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray
    ) -> StepResult:
        """Episode ends and autoreset; the step's arrays, before any dict is built."""
        finished = terminated | truncated
        env_out, agent_out, t = self._env_out, self._agent_out, self.t
        user = dict(self._user_step) if self._user else None
        result = StepResult(
            self._obs, rewards, terminated, truncated, env_out, agent_out, t, user
        )
        if finished.any():
            envs = np.flatnonzero(finished)
            result.episode = self.episodes.finish(envs)
            result.finished = finished
            self.done[envs] = True
            if self.autoreset:
                result.final_obs = self._obs.copy()
                result.t = t.copy()  # the reset below zeroes the clocks of envs
                starts = self._sample_starts(envs, None, None, self.rngs)
                self._begin(envs, starts)
                result.obs = self._obs
        return result

    def _public(self, r: StepResult) -> tuple:
        """The Gymnasium-style return of :meth:`step` from a :class:`StepResult`."""
        infos = self._infos_of(r.env_out, r.agent_out, r.t, r.user)
        if r.finished is not None:
            infos["formation_episode"] = r.episode
            infos["_formation_episode"] = r.finished
            if r.final_obs is not None:
                infos["final_obs"] = r.final_obs
                infos["_final"] = r.finished
                infos["final_info"] = {
                    k: v.copy() for k, v in infos.items() if isinstance(v, np.ndarray)
                }
        shape = (self.num_envs, self.n_agents)
        term_n = np.empty(shape, dtype=bool)
        term_n[...] = r.terminated[:, None]
        trunc_n = np.empty(shape, dtype=bool)
        trunc_n[...] = r.truncated[:, None]
        return r.obs, r.rewards, term_n, trunc_n, infos

    def current_result(self) -> StepResult:
        """The current instant as a :class:`StepResult` (after a reset: no episode)."""
        user = dict(self._user_step) if self._user else None
        zeros = np.zeros(self.num_envs, dtype=bool)
        return StepResult(
            self._obs, self._rewards, zeros, zeros, self._env_out, self._agent_out, self.t, user
        )  # fmt: skip

    def step_result(self, actions: Any) -> StepResult:
        """:meth:`step` without building the infos dict (for the single-team shells).

        Same effects as :meth:`step`; returns the arrays of the step as a
        :class:`StepResult` (per-team terminations, the kernel's metric arrays).
        """
        self._step_only = True
        try:
            return self.step(actions)
        finally:
            self._step_only = False

    # ------------------------------------------------------------------ infos
    def current_infos(self) -> dict[str, Any]:
        """The metrics of the current instant as arrays (as a reset returns them)."""
        return self._step_infos()

    def _step_infos(self) -> dict[str, Any]:
        """The metrics of the current instant as arrays (views of fresh arrays)."""
        user = self._user_step if self._user else None
        return self._infos_of(self._env_out, self._agent_out, self.t, user)

    def _infos_of(self, env_out, agent_out, t, user) -> dict[str, Any]:
        infos = team_arrays(env_out, agent_out, t, self.task.dt)
        if user:
            infos.update(user)
        return infos

    @property
    def observations(self) -> np.ndarray:
        """Copy of the current observations ``(num_envs, n, obs_dim)``."""
        return self._obs.copy()

    def seeds(self) -> list[int | None]:
        """The seed each environment was last seeded with (``None`` if unseeded)."""
        return list(self._seeds)
