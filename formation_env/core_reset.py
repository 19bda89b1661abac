"""The batched core's resets: options, seeds and start poses.

:class:`ResetMixin` holds :meth:`~formation_env.core.FormationCore.reset` and what it
needs: option and seed checks (everything that can fail runs before anything
changes), the start poses of a scenario, a hook or ``initial_state`` (drawn again
until clear of the obstacles), the construction-time check that obstacles leave room
for starts, and :meth:`ResetMixin._begin`, which puts new episodes into environments
(the autoreset uses it too).
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from gymnasium import logger
from gymnasium.utils import seeding

from formation_env.autoreset import check_reset_mask
from formation_env.config import check_initial_state, validate_seed
from formation_env.dynamics._common import R_APPLIED, R_COS, R_SIN, R_U
from formation_env.hooks import overrides
from formation_env.obstacles import START_TRIES, first_overlap
from formation_env.scenarios import random_start

__all__ = ["ResetMixin", "START_ROOM_DRAWS", "START_ROOM_MIN"]

START_ROOM_DRAWS = 256
"""Trial starts drawn at construction to check that obstacles leave room for starts."""
START_ROOM_MIN = 0.1
"""Least clear fraction of random starts an env with obstacles is built with."""

SERIAL_START_PAIRS = 4096
"""Starts of fewer than this many robot pairs (``len(envs) n^2``) run on one thread:
a ``prange`` launch costs tens of microseconds, the task kernel about 15 ns a pair."""
_RESET_OPTIONS = ("initial_state", "spawn_radius", "reset_mask")
_QUIET_OPTIONS = ("options",)
"""Ignored without a warning: PettingZoo's API tests pass ``{"options": 1}`` only to
check that ``reset`` takes options; any other unknown key (a typo) is warned about."""


class ResetMixin:
    """The reset half of :class:`~formation_env.core.FormationCore` (see there)."""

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
        self._autoreset.cleared(mask)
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
        return check_reset_mask(mask, self.num_envs, self._needs_reset)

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
        """A hook's start poses, checked as ``initial_state`` is (or an error naming it).

        Finite, in range, no overlap.
        """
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

    def _restart(
        self, envs: np.ndarray, handed_out: bool = True, obs_in_place: bool = False
    ) -> None:
        """Autoreset: new episodes in ``envs``, from their own generators.

        ``handed_out``: whether the current output arrays may be held outside (then
        the new episodes' first instant goes into copies of them); ``obs_in_place``:
        but the observations are not (see :meth:`_begin`).
        """
        starts = self._sample_starts(envs, None, None, self.rngs)
        self._begin(envs, starts, handed_out, obs_in_place)

    def _final_obs(self, envs: np.ndarray) -> np.ndarray:
        """``final_obs`` of a same-step autoreset: the rows ``envs``, zeros elsewhere.

        The rows of the environments that did not finish are zeros, as in
        ``final_info`` (Gymnasium's masked entries), not a second copy of the
        returned observations: a dense copy cost 8192 teams of ten 1.3-1.8 ms at
        every step that ended an episode (22 MB once more), and a fresh zero array
        0.6-0.8 ms. The last one is reused once nothing outside holds it (as the
        step's outputs are, :meth:`_outputs`): only its written rows are cleared.
        """
        obs = self._obs
        spare, self._final_spare = self._final_spare, None
        # Held only by `spare`, the name `out` and getrefcount's argument.
        if spare is not None and sys.getrefcount(out := spare[0]) <= 3:
            out[spare[1]] = 0.0
        else:
            out = np.zeros(obs.shape, dtype=obs.dtype)
        out[envs] = obs[envs]
        self._final_spare = (out, envs)
        return out

    def _begin(
        self,
        envs: np.ndarray,
        starts: np.ndarray,
        handed_out: bool = True,
        obs_in_place: bool = False,
    ) -> None:
        """Put new episodes into ``envs`` and evaluate their first instant.

        ``handed_out``: whether the current output arrays may be held outside (a
        reset's, a step's infos); then the first instant is written into copies of
        them, else (the arrays of a step not yet returned) in place.
        ``obs_in_place``: the observations are written in place all the same (a
        same-step autoreset: its infos are handed out, its observations not yet).
        """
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
        if handed_out:
            if not obs_in_place:
                self._obs = self._obs.copy()
            self._env_out = self._env_out.copy()
            self._agent_out = self._agent_out.copy()
        # A few new episodes start on one thread: waking the pool for them cost
        # more than their work (0.13 ms a step at 8192 x 3, about 2 restarts a step).
        few = len(envs) * self.n_agents**2 < SERIAL_START_PAIRS
        self._run_task(mask, True, None, serial=few)
        self.episodes.start(mask)
        self._apply_hooks(mask, None, None, None)
