"""The one episode loop: controllers on the batched core, episodes out.

:func:`rollout` runs a controller on every environment of a
:func:`formation_env.vector_env` (``autoreset=False``) until each episode ends, and
returns one :class:`Episode` per environment: its seed, the env's own metrics
(``infos["formation_episode"]``, never recomputed), its share of the stepping time
and, on request, its trajectory and the commands applied (``u``, ``[v, omega]``,
wheel speeds). The benchmark runner, the agents' evaluation, the videos, the
renderer's ``record_episode`` and the paper's experiments all run through it.

:func:`rollout_seeds` runs a list of seeded episodes on a smaller batch: when an
episode ends, its environment starts the next pending one (a partial reset,
``reset_mask``), so that no environment steps a finished, frozen episode. It needs a
controller whose actions for one environment depend on that environment alone
(:func:`refills`); then each episode depends only on its seed, never on the batch
around it, and the episodes are those of one-at-a-time runs.

:func:`run_episodes` is the seeded evaluation over many episodes: episode ``k`` of a
run with ``seed = s`` starts as ``parallel_env`` reset with ``seed = s + k``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_env.trace import NO_LIMIT, Trace

__all__ = [
    "Episode",
    "rollout",
    "rollout_seeds",
    "refills",
    "run_episodes",
    "batch_policy",
    "record_episode",
]


@dataclass
class Episode:
    """One finished (or stopped) episode of a rollout.

    Attributes:
        env: index of the environment in the batch.
        seed: the reset seed of the episode.
        metrics: the env's episode metrics (Python numbers; NaN for a time that
            does not exist), empty if the rollout stopped first (``max_steps``).
        wall_s: the episode's share of the stepping time [s] (controller and env).
        trajectory: ``time_s`` ``(T,)`` [s], ``poses`` ``(T, n, 3)`` (``(T, n, 2)``
            for point robots), ``front_points`` ``(T, n, 2)`` [m],
            ``formation_error`` and ``min_distance`` ``(T,)`` [m], and with
            ``commands``: ``u`` (commanded front-point velocity [m/s]),
            ``v_omega`` (applied ``[v, omega]`` [m/s, rad/s]) and ``wheels``
            (``[right, left]`` [rad/s]), each ``(T, n, 2)`` with the commands of the
            step that led to each sample (zero at ``t = 0``); ``None`` unless traced.
    """

    env: int
    seed: int | None
    metrics: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    trajectory: dict[str, np.ndarray] | None = None


def batch_policy(controller: Any, env: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``observations (B, n, obs_dim) -> actions (B, n, 2)`` for any controller.

    A controller with ``act_batch`` is used as it is; one with only the dict form
    ``act(observations) -> actions`` (keyed by agent) is called per environment.

    Raises:
        TypeError: the object has neither.
    """
    if hasattr(controller, "act_batch"):
        return controller.act_batch
    if not hasattr(controller, "act"):
        raise TypeError(
            f"a controller needs act_batch(observations) or act(observations); "
            f"{type(controller).__name__} has neither"
        )
    agents = env.task.agents

    def act(obs: np.ndarray) -> np.ndarray:
        out = np.zeros((obs.shape[0], obs.shape[1], 2))
        for b in range(obs.shape[0]):
            actions = controller.act(dict(zip(agents, obs[b], strict=True)))
            out[b] = np.stack(
                [np.asarray(actions[a], dtype=np.float64) for a in agents]
            )
        return out

    return act


def _is_factory(controller: Any) -> bool:
    """A class, or a callable without the controller methods, builds a controller."""
    return isinstance(controller, type) or not (
        hasattr(controller, "act") or hasattr(controller, "act_batch")
    )


def _python(value: Any) -> Any:
    return value.item() if hasattr(value, "item") else value


def _close(
    episodes: list[Episode],
    finished: np.ndarray,
    infos: dict,
    wall: np.ndarray,
    tracer: Trace,
    on_episode: Callable[[Episode], None] | None,
) -> None:
    """Fill in the episodes that ended on this step and report them."""
    for b in np.flatnonzero(finished):
        episode = episodes[b]
        if episode.metrics:
            continue  # a frozen environment's episode, reported when it ended
        episode.metrics = {
            k: _python(v[b]) for k, v in infos["formation_episode"].items()
        }
        episode.wall_s = float(wall[b])
        episode.trajectory = tracer.arrays(int(b))
        if on_episode is not None:
            on_episode(episode)


def _check_frozen(env: Any) -> None:
    if getattr(env, "autoreset", False):
        raise ValueError(
            "rollout needs an env made with autoreset=False (vector_env(B, "
            "autoreset=False, ...)); with autoreset every episode restarts at once"
        )


def _step(
    env: Any, act: Callable[[np.ndarray], np.ndarray], obs: np.ndarray, wall: np.ndarray
) -> tuple[np.ndarray, dict]:
    """One step of every running environment; its time shared into ``wall`` [s]."""
    active = ~env.done
    start = time.perf_counter()
    obs, _, _, _, infos = env.step(act(obs))
    # Each running episode owns an equal share of the step's time, so that the
    # shares of a batch add up to its stepping time.
    wall[active] += (time.perf_counter() - start) / np.count_nonzero(active)
    return obs, infos


"""Steps of one compiled call when nothing else bounds it (episodes end first)."""


def _compiled(controller: Any, env: Any) -> tuple[Any, tuple] | None:
    """``(loop, law)`` when the controller and ``env`` offer the fused path, else ``None``.

    A controller offers it with ``compiled_loop(env)`` (the analytic laws of
    ``baselines``), the env with ``compiled_step`` (:mod:`formation_env.fused`).
    """
    offer = getattr(controller, "compiled_loop", None)
    if offer is None or not hasattr(env, "compiled_step"):
        return None
    if env.compiled_reason() is not None:
        return None
    return offer(env)


def _advance(
    env: Any,
    act: Callable[[np.ndarray], np.ndarray],
    fused: tuple[Any, tuple] | None,
    obs: np.ndarray,
    wall: np.ndarray,
    tracer: Trace,
    limit: int = NO_LIMIT,
) -> tuple[np.ndarray, dict, int]:
    """One step, or with ``fused`` up to ``limit`` steps in one compiled call.

    Returns the last step's observations and infos and the steps taken. The fused
    call stops at the first step that ends an episode, so the episodes and their
    time shares are those of single steps, and it writes the traced environments'
    samples on the way (:meth:`Trace.loop_buffers`); a step the law hands back
    (``formation_env.fused.LAW_FALLBACK``) is taken by :func:`_step`.
    """
    if fused is not None:
        active = ~env.done
        limit = min(tracer.horizon(env), limit)
        start = time.perf_counter()
        buffers = tracer.loop_buffers(env)
        steps, out = env.compiled_step(*fused, limit, buffers)
        tracer.flush(env, buffers)
        if out is not None:
            wall[active] += (time.perf_counter() - start) / np.count_nonzero(active)
            return out[0], out[4], steps
    obs, infos = _step(env, act, obs, wall)
    return obs, infos, 1


def refills(controller: Any) -> bool:
    """Whether one environment of a batch may start a new episode while others run.

    A controller says so by having ``reset_envs(mask)``: it forgets what it kept of
    the environments where the ``(num_envs,)`` bool ``mask`` is true, and it
    promises that its actions for one environment depend on that environment's
    observations (and state) alone, to the last bit, whatever the batch around
    them. Statelessness is not enough: a network's batched matrix products round
    differently with the batch size and a row's place in it (about 1e-7 in a
    float32 action), and episodes amplify that, so a learned controller's records
    depend on how its episodes were batched. Every other controller runs in fixed
    batches (:func:`rollout`).
    """
    return callable(getattr(controller, "reset_envs", None))


def _check_seeds(seeds: Any, num_envs: int) -> list[int]:
    seeds = list(seeds)
    for seed in seeds:
        if (
            isinstance(seed, (bool, np.bool_))
            or not isinstance(seed, (int, np.integer))
            or seed < 0
        ):
            raise ValueError(
                f"rollout_seeds needs non-negative integer seeds, got {seed!r}"
            )
    if len(seeds) < num_envs:
        raise ValueError(
            f"rollout_seeds got {len(seeds)} seeds for {num_envs} environments; "
            f"pass at least one seed per environment, or build the env with "
            f"vector_env({max(1, len(seeds))}, autoreset=False, ...)"
        )
    return [int(seed) for seed in seeds]


class _Queue:
    """The episodes of :func:`rollout_seeds`: which one each environment runs."""

    def __init__(self, seeds: list[int], num_envs: int, traced: set[int]) -> None:
        self.seeds, self.traced = seeds, traced
        self.out = [Episode(b, s) for b, s in enumerate(seeds)]
        self.running = self.out[:num_envs]
        self.position = list(range(num_envs))  # each env's episode, in `seeds`
        self.next = num_envs

    def refill(self, finished: np.ndarray) -> np.ndarray | None:
        """Give the next pending episodes to the finished envs; their mask, if any."""
        ends = np.flatnonzero(finished)[: len(self.seeds) - self.next]
        if not len(ends):
            return None
        mask = np.zeros(len(self.running), dtype=bool)
        mask[ends] = True
        for b in ends:
            episode = self.out[self.next]
            episode.env = int(b)
            self.running[b] = episode
            self.position[b] = self.next
            self.next += 1
        return mask

    def reset_seeds(self) -> list[int]:
        """One seed per environment: each one's current episode's."""
        return [episode.seed for episode in self.running]

    def is_traced(self, b: int) -> bool:
        return self.position[b] in self.traced


def rollout_seeds(
    controller: Any,
    env: Any,
    seeds: Iterable[int],
    *,
    trace: Iterable[int] | bool = (),
    stride: int = 1,
    commands: bool = False,
    on_episode: Callable[[Episode], None] | None = None,
) -> list[Episode]:
    """One episode per seed, on the environments of ``env``, refilled as they end.

    The first ``num_envs`` episodes start together; whenever episodes end, their
    environments start the next pending seeds (``reset(seed=...,
    options={"reset_mask": ...})``, and the controller's ``reset_envs(mask)``), so every step advances live episodes until the queue runs dry. With
    a controller that :func:`refills`, an environment's episode depends on its seed
    alone: each episode is the one that ``rollout`` gives on its own.

    Args:
        controller: a controller that :func:`refills` accepts; its ``reset(seed)``
            is called once first with the first seed.
        env: a ``vector_env(num_envs, autoreset=False, ...)`` with ``num_envs`` at
            most the number of seeds.
        seeds: the episodes' reset seeds, in order.
        trace: positions in ``seeds`` of the episodes whose trajectories to keep,
            or ``True`` for all.
        stride: keep every ``stride``-th step of traced episodes (and always the
            first and the last instant) [steps].
        commands: also keep the applied commands in the trajectories.
        on_episode: called with each :class:`Episode` as it finishes (its ``env``
            is the environment it ran on).

    Returns:
        The episodes, in the order of ``seeds``.

    Raises:
        ValueError: ``env`` resets finished environments itself (autoreset), fewer
            seeds than environments, a seed that is no non-negative integer, or a
            controller that may keep per-episode state (see :func:`refills`).
    """
    _check_frozen(env)
    B = env.num_envs
    seeds = _check_seeds(seeds, B)
    if not refills(controller):
        raise ValueError(
            f"{type(controller).__name__} has no reset_envs(mask), so nothing says "
            f"that an environment may start a new episode while the others run (its "
            f"actions could depend on the batch, or on earlier episodes); run its "
            f"episodes with rollout(), or give it reset_envs(mask) if its actions "
            f"for one environment depend on that environment alone"
        )
    queue = _Queue(seeds, B, set(range(len(seeds))) if trace is True else set(trace))
    tracer = Trace([b for b in range(B) if b in queue.traced], stride, commands)
    act = batch_policy(controller, env)
    if hasattr(controller, "reset"):
        controller.reset(seed=seeds[0])
    obs, infos = env.reset(seed=seeds[:B])
    tracer.sample(env, infos, None)
    wall = np.zeros(B)
    fused = _compiled(controller, env)
    while not env.done.all():
        obs, infos, _ = _advance(env, act, fused, obs, wall, tracer)
        finished = infos.get("_formation_episode")
        tracer.sample(env, infos, finished)
        if finished is None:
            continue
        _close(queue.running, finished, infos, wall, tracer, on_episode)
        mask = queue.refill(finished)
        if mask is not None:
            obs, infos = env.reset(
                seed=queue.reset_seeds(), options={"reset_mask": mask}
            )
            controller.reset_envs(mask)
            wall[mask] = 0.0
            for b in np.flatnonzero(mask):
                tracer.restart(int(b), queue.is_traced(int(b)))
            tracer.sample(env, infos, None)
    return queue.out


def rollout(
    controller: Any,
    env: Any,
    seed: int | None = None,
    *,
    options: dict | None = None,
    trace: Iterable[int] | bool = (),
    stride: int = 1,
    commands: bool = False,
    on_episode: Callable[[Episode], None] | None = None,
    on_step: Callable[[Any], None] | None = None,
    max_steps: int | None = None,
) -> list[Episode]:
    """Run ``controller`` on every environment of ``env`` until each episode ends.

    Args:
        controller: a controller (``act_batch``, or the dict form ``act``); its
            ``reset(seed)`` is called first, if it has one.
        env: a ``vector_env(num_envs, autoreset=False, ...)`` (or a core).
        seed: reset seed (environment ``b`` gets ``seed + b``).
        options: reset options (``initial_state``, ``spawn_radius``).
        trace: indices of environments whose trajectories to keep, or ``True``
            for all.
        stride: keep every ``stride``-th step of traced environments (and always
            the first and the last instant) [steps].
        commands: also keep the applied commands in the trajectories.
        on_episode: called with each :class:`Episode` as it finishes.
        on_step: called with ``env`` after the reset and after every step (frames
            for videos).
        max_steps: stop after this many steps even if episodes still run; those
            episodes are returned with empty metrics.

    Returns:
        The episodes, in environment order.

    Raises:
        ValueError: ``env`` resets finished environments itself (autoreset).
    """
    _check_frozen(env)
    B = env.num_envs
    traced = range(B) if trace is True else (trace or ())
    tracer = Trace(traced, stride, commands)
    act = batch_policy(controller, env)
    if hasattr(controller, "reset"):
        controller.reset(seed=seed)
    obs, infos = env.reset(seed=seed, options=options)
    seeds = env.seeds()
    episodes = [Episode(b, seeds[b]) for b in range(B)]
    tracer.sample(env, infos, None)
    if on_step is not None:
        on_step(env)
    wall = np.zeros(B)
    steps = 0
    # Frames for videos need every step in Python.
    fused = _compiled(controller, env) if on_step is None else None
    while not env.done.all() and (max_steps is None or steps < max_steps):
        limit = NO_LIMIT if max_steps is None else max_steps - steps
        obs, infos, taken = _advance(env, act, fused, obs, wall, tracer, limit)
        steps += taken
        finished = infos.get("_formation_episode")
        tracer.sample(env, infos, finished)
        if on_step is not None:
            on_step(env)
        if finished is not None:
            _close(episodes, finished, infos, wall, tracer, on_episode)
    for episode in episodes:
        if not episode.metrics:
            episode.wall_s = float(wall[episode.env])
            episode.trajectory = tracer.arrays(episode.env)
    return episodes


def run_episodes(
    controller: Any,
    episodes: int,
    seed: int = 0,
    chunk: int = 256,
    **env_kwargs: Any,
) -> dict[str, np.ndarray]:
    """Run ``episodes`` seeded episodes to their end; return per-episode metrics.

    Args:
        controller: a controller, or a factory ``f(env) -> controller`` (called
            once per chunk, with that chunk's env).
        episodes: number of episodes.
        seed: episode ``k`` is seeded ``seed + k``.
        chunk: episodes stepped together (a memory bound).
        **env_kwargs: environment keyword arguments (e.g. ``scenario``).

    Returns:
        ``(episodes,)`` arrays, one per metric of the registry.
    """
    import formation_env

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    parts: dict[str, list] = {}
    for first in range(0, episodes, chunk):
        size = min(chunk, episodes - first)
        env = formation_env.vector_env(size, autoreset=False, **env_kwargs)
        ctrl = controller(env) if _is_factory(controller) else controller
        for episode in rollout(ctrl, env, seed + first):
            for key, value in episode.metrics.items():
                parts.setdefault(key, []).append(value)
    return {
        key: np.asarray([math.nan if v is None else v for v in values])  # fmt: skip
        for key, values in parts.items()
    }


def _frame_every(every: Any, dt: float) -> int:
    """Frames every ``every`` steps; default real time at 25 fps or less."""
    if every is None:
        return max(1, math.ceil(1.0 / (25.0 * dt) - 1e-9))
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    return int(every)


def record_episode(
    env_kwargs: dict[str, Any],
    controller: Any,
    path: str | Any,
    seed: int | None,
    max_steps: int | None = None,
    *,
    every: int | None = None,
    fps: float | None = None,
) -> Any:
    """Run one episode of a controller through :func:`rollout` and write a video.

    Args:
        env_kwargs: environment keyword arguments (JSON values), e.g.
            ``{"scenario": "triangle"}``; ``render_mode`` may be omitted.
        controller: a controller (``act_batch``, or the dict form ``act``), or a
            class or callable that takes the env and returns one.
        path: output ``.gif`` or ``.mp4``.
        seed: reset seed of the episode.
        max_steps: stop after this many steps [steps]; default the episode's
            ``max_cycles``.
        every: keep every ``every``-th step as a frame; default so that the video
            plays in real time at 25 fps or less (every 4th step at ``dt = 0.01 s``).
        fps: playback rate [frames/s]; default real time, ``1 / (every * dt)``.

    Returns:
        The path written (a ``pathlib.Path``).

    Raises:
        ValueError: ``env_kwargs`` asks for another render mode, or bad ``every``,
            ``max_steps`` or ``fps``.
        gymnasium.error.DependencyNotInstalled: pygame is missing
            (``pip install "formation-env[render]"``).
    """
    import formation_env
    from formation_env.rendering import Renderer, save_video

    kwargs = dict(env_kwargs)
    mode = kwargs.pop("render_mode", "rgb_array")
    if mode not in (None, "rgb_array"):
        raise ValueError(
            f"record_episode renders with render_mode='rgb_array'; drop render_mode="
            f"{mode!r} from env_kwargs"
        )
    env = formation_env.vector_env(1, autoreset=False, **kwargs)
    if _is_factory(controller):
        if not callable(controller):
            raise TypeError(
                "controller must have act(observations) -> actions, or be a callable "
                f"that builds one from the env; got {type(controller).__name__}"
            )
        controller = controller(env)
    if max_steps is not None and (isinstance(max_steps, bool) or max_steps < 0):
        raise ValueError(f"max_steps must be >= 0, got {max_steps!r}")
    every = _frame_every(every, env.task.dt)
    fps = 1.0 / (every * env.task.dt) if fps is None else fps
    renderer = Renderer(env.task, "rgb_array")
    frames: list[np.ndarray] = []

    def frame(e: Any) -> None:
        steps = int(e.t[0])
        if steps % every == 0 or e.done[0]:
            frames.append(renderer.draw(e.poses[0], steps * e.task.dt))

    try:
        renderer.reset()
        rollout(controller, env, seed, on_step=frame, max_steps=max_steps)
        if int(env.t[0]) % every and not env.done[0]:
            frame_now = renderer.draw(env.poses[0], int(env.t[0]) * env.task.dt)
            frames.append(frame_now)  # always show how the episode ended
    finally:
        renderer.close()
    return save_video(frames, path, fps)
