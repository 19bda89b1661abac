"""Speed benchmark: formation_env next to MPE2, VMAS and navground, interleaved.

Seven sections, each printed as a Markdown table; every ratio compares figures taken in
the same run, one thread per side, with the sides timed alternately in rounds
(A, B, A, B, ...) so that drifts of the machine (frequency scaling, other load) hit
both alike; each figure is the best round.

(a) ``formation_env.parallel_env(n_agents=N)`` steps/s through the PettingZoo dict API
    (random actions from a fixed seed) next to MPE2's newest ``simple_spread_v*``
    (``parallel_env(N=N, continuous_actions=True)``), N = 3, 10, 30.
(b) ``formation_env.vector_env(B, n_agents=N)`` agent-steps/s (``B * N * steps/s``)
    next to VMAS on the CPU (one torch thread) in a scenario written here: N agents
    with VMAS's ``DiffDrive`` dynamics and VMAS's pairwise collision physics
    (``collide=True``; ``--no-vmas-collide`` turns it off), a trivial observation and
    zero reward, at the same B and N.
(c) ``vector_env(B, num_threads=2)`` next to ``num_threads=1`` at B = 8192.
(d) The benchmark loop: the ``vector_field`` preset on ``triangle``, ``crowd10`` and
    ``crowd30`` through :func:`formation_env.rollout.rollout` (one process), for
    several batch sizes, next to navground (C++): one world of two-wheeled agents
    with ORCA, stepped by ``world.run(steps, dt)`` on one thread. The controller's
    share of the loop's time is measured too.
(e) The SB3 training throughput of ``formation-train`` (a short PPO run of the default
    preset, in a subprocess).
(f) The numba cold compile (empty ``NUMBA_CACHE_DIR``) and the warm start (cache
    filled): ``import formation_env``, ``vector_env(...).reset()``, one ``step()``, in
    fresh subprocesses.
(g) The controllers' cost in default settings: ``act_batch`` plus ``step`` of
    ``vector_env(16, scenario="crowd30")`` per controller, as a multiple of
    ``vector_field``'s, in a fresh process with none of the thread variables set
    (none of this script's either) and one other busy process beside it: the
    regression check of the thread clash between numba, OpenMP, BLAS and torch.

mpe2, vmas and navground are optional peers of this script, not dependencies of the
package (``pip install mpe2 vmas navground``); a missing one is skipped with a message. Run
from the repository root::

    python benchmarks/speed.py             # full run, about 7 minutes
    python benchmarks/speed.py --quick     # about 1 minute
    python benchmarks/speed.py --json speed.json
"""

from __future__ import annotations

import os

# One thread everywhere, set before numpy and torch load their thread pools: the
# comparison is per core, and small batches are slower with more threads anyway.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import gc  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import pkgutil  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import formation_env  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling module below
import speed_profile  # noqa: E402

PARALLEL_N = (3, 10, 30)
VECTOR_N = (3, 10, 30)
VECTOR_BATCH = (1, 64, 1024, 8192)
THREADS_BATCH = 8192
LOOP_SCENARIOS = ("triangle", "crowd10", "crowd30")
LOOP_BATCH = (1, 16, 64, 256, 1024)
LOOP_BATCH_QUICK = (16, 256)
COST_CONTROLLERS = ("vector_field", "khatib", "cbf", "ppo", "residual_ppo")
COST_SCENARIO = "crowd30"
COST_BATCH = 16
DEFAULT_THREAD_VARS = (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
    "NUMBA_THREADING_LAYER", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT",
)  # fmt: skip
"""Variables that section (g) removes: it measures what a user's plain script gets."""
MAX_CYCLES = 1000
"""Episode length [steps] of (a)-(c); episodes that end are reset while timed."""
DT = 0.01
"""Sample period [s] of every side (formation_env's default, the paper's 100 Hz)."""
SEED = 0
NAVGROUND_STEPS = 1000
"""Steps of one timed ``world.run`` call of navground."""
TARGETS = {
    "parallel": {3: 10.0, 30: 100.0},
    "vector": {(1024, 10): 5.0, (8192, 10): 5.0, (8192, 3): 5.0},
    "threads": 1.7,
    "loop": 1.0,
    "controllers": 5.0,
}
"""The speed targets of the core rewrite (ratios); reported, never asserted."""

StepFn = Callable[[int], "int | None"]
"""One timed unit of work: ``step(k)`` returns its work count (``None``: 1)."""


# ---------------------------------------------------------------------------- timing
def _time(step: StepFn, seconds: float, min_steps: int) -> float:
    """Call ``step(k)`` for ``k = 0, 1, ...`` for about ``seconds``; return work/s.

    Args:
        step: the unit of work; returns how much it did (``None`` counts 1).
        seconds: minimum timed duration [s].
        min_steps: minimum number of timed calls.

    Returns:
        Work per second (steps/s when ``step`` returns ``None``).
    """
    step(0)  # warm-up: first-call allocations and caches
    work = calls = 0
    start = time.perf_counter()
    elapsed = 0.0
    while elapsed < seconds or calls < min_steps:
        done = step(calls)
        work += 1 if done is None else done
        calls += 1
        elapsed = time.perf_counter() - start
    return work / elapsed


def _interleave(
    sides: dict[str, StepFn], rounds: int, seconds: float, min_steps: int
) -> dict[str, float]:
    """Best work/s of each side over ``rounds`` alternating rounds."""
    best = dict.fromkeys(sides, 0.0)
    for _ in range(rounds):
        for name, step in sides.items():
            gc.collect()
            best[name] = max(best[name], _time(step, seconds, min_steps))
    return best


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- peers
def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def have_peer(name: str) -> bool:
    """Whether the optional peer distribution ``name`` is installed."""
    return _version(name) is not None


def mpe_spread_module() -> Any:
    """MPE2's newest ``simple_spread_v*`` module (``v3`` in 1.1, ``v4`` in 1.2, ...).

    Raises:
        ImportError: mpe2 is missing or ships no ``simple_spread_v*``.
    """
    import mpe2

    found = []
    for info in pkgutil.iter_modules(mpe2.__path__):
        match = re.fullmatch(r"simple_spread_v(\d+)", info.name)
        if match:
            found.append((int(match.group(1)), info.name))
    if not found:
        raise ImportError(f"mpe2 {_version('mpe2')} has no simple_spread_v* module")
    return importlib.import_module(f"mpe2.{max(found)[1]}")


NAVGROUND_YAML = """
type: Cross
side: {side}
tolerance: 0.5
agent_margin: 0.1
groups:
  - type: thymio
    number: {n}
    radius: 0.08
    control_period: {control_period}
    kinematics: {{type: 2WDiff, wheel_axis: 0.094, max_speed: 0.166}}
    behavior: {{type: ORCA, optimal_speed: 0.12, horizon: 5.0, safety_margin: 0.02}}
    state_estimation: {{type: Bounded, range: 100.0}}
"""
"""navground's ``Cross`` scenario: agents shuttle between the four sides of a square
(they never idle); two-wheeled (``2WDiff``) Thymio-sized agents with ORCA that see
every other agent (like formation_env's observation)."""


def navground_world(n: int, control_period: float = 0.0) -> Any:
    """One navground world of ``n`` two-wheeled ORCA agents (density kept over n).

    Args:
        n: number of agents.
        control_period: ORCA's period [s]; 0 runs it every step.

    Returns:
        The world (``world.run(steps, dt)`` steps it).
    """
    from navground import sim

    side = 2.0 * (n / 10) ** 0.5
    yaml = NAVGROUND_YAML.format(n=n, side=side, control_period=control_period)
    return sim.load_scenario(yaml).make_world(seed=SEED)


def _navground_stepper(n: int, control_period: float) -> StepFn:
    world = navground_world(n, control_period)

    def step(k: int) -> int:
        world.run(NAVGROUND_STEPS, DT)
        return NAVGROUND_STEPS * n

    return step


# ------------------------------------------------------------------ (a) dict API
def _dict_stepper(env: Any) -> StepFn:
    """Step a PettingZoo parallel env with 256 pre-drawn random actions, in a cycle."""
    env.reset(seed=SEED)
    rng = np.random.default_rng(SEED)
    space = env.action_space(env.possible_agents[0])
    actions = [
        {
            a: rng.uniform(space.low, space.high).astype(np.float32)
            for a in env.possible_agents
        }
        for _ in range(256)
    ]

    def step(k: int) -> None:
        env.step(actions[k % 256])
        if not env.agents:
            env.reset()

    return step


def section_parallel(
    ns: Sequence[int], rounds: int, seconds: float, mpe: bool = True
) -> list[dict[str, Any]]:
    """(a) ParallelEnv steps/s next to MPE2 simple_spread.

    Args:
        ns: team sizes.
        rounds: interleaved rounds.
        seconds: seconds per side per round.
        mpe: include MPE2 (it must be installed).

    Returns:
        One row per N: ``n_agents``, ``formation_env``, ``mpe2`` (steps/s or None).
    """
    spread = mpe_spread_module() if mpe else None
    rows = []
    for n in ns:
        env = formation_env.parallel_env(n_agents=n, max_cycles=MAX_CYCLES, dt=DT)
        sides = {"formation_env": _dict_stepper(env)}
        if spread is not None:
            peer = spread.parallel_env(
                N=n, continuous_actions=True, max_cycles=MAX_CYCLES
            )
            sides["mpe2"] = _dict_stepper(peer)
        best = _interleave(sides, rounds, seconds, min_steps=5)
        rows.append(
            {"n_agents": n, **{k: best.get(k) for k in ("formation_env", "mpe2")}}
        )
        _log(f"[a parallel] N={n}: {rows[-1]}")
    return rows


# ------------------------------------------------------------- (b) batched arrays
def _formation_vector(batch: int, n: int, threads: int = 1) -> StepFn:
    env = formation_env.vector_env(
        batch, n_agents=n, max_cycles=MAX_CYCLES, dt=DT, num_threads=threads
    )
    env.reset(seed=SEED)
    rng = np.random.default_rng(SEED)
    actions = [rng.uniform(-1, 1, (batch, n, 2)).astype(np.float32) for _ in range(4)]

    def step(k: int) -> None:
        env.step(actions[k % 4])

    return step


def _vmas_scenario_class() -> type:
    """A VMAS scenario: N differential-drive agents, collisions on or off."""
    import torch
    from vmas.simulator.core import Agent, Sphere, World
    from vmas.simulator.dynamics.diff_drive import DiffDrive
    from vmas.simulator.scenario import BaseScenario

    class DiffDriveTeam(BaseScenario):
        """N agents with VMAS's ``DiffDrive``; trivial observation, zero reward."""

        def make_world(self, batch_dim: int, device: Any, **kwargs: Any) -> World:
            n_agents = kwargs.pop("n_agents", 3)
            collide = kwargs.pop("collide", True)
            if kwargs:
                raise ValueError(f"unknown scenario kwargs {sorted(kwargs)}")
            world = World(batch_dim, device, dt=DT, substeps=1)
            for i in range(n_agents):
                world.add_agent(
                    Agent(
                        name=f"robot_{i}",
                        shape=Sphere(radius=0.0375),  # formation_env's body radius
                        collide=collide,  # VMAS's pairwise collision forces
                        u_range=1.0,  # actions are [v, omega] in [-1, 1]
                        dynamics=DiffDrive(world, integration="rk4"),
                    )
                )
            return world

        def reset_world_at(self, env_index: int | None = None) -> None:
            world = self.world
            rows = world.batch_dim if env_index is None else 1
            for agent in world.agents:
                pos = torch.empty((rows, 2), device=world.device).uniform_(-1.0, 1.0)
                rot = torch.empty((rows, 1), device=world.device).uniform_(
                    -np.pi, np.pi
                )
                if env_index is not None:
                    pos, rot = pos[0], rot[0]
                agent.set_pos(pos, batch_index=env_index)
                agent.set_rot(rot, batch_index=env_index)

        def observation(self, agent: Agent) -> Any:
            state = agent.state
            return torch.cat((state.pos, state.vel, state.rot), dim=-1)

        def reward(self, agent: Agent) -> Any:
            return torch.zeros(self.world.batch_dim, device=self.world.device)

    return DiffDriveTeam


def _vmas_vector(batch: int, n: int, collide: bool) -> StepFn:
    import torch
    import vmas

    env = vmas.make_env(
        scenario=_vmas_scenario_class()(),
        num_envs=batch,
        device="cpu",
        continuous_actions=True,
        seed=SEED,
        max_steps=MAX_CYCLES,
        n_agents=n,
        collide=collide,
    )
    env.reset()
    gen = torch.Generator().manual_seed(SEED)
    actions = [
        [torch.rand((batch, 2), generator=gen) * 2.0 - 1.0 for _ in range(n)]
        for _ in range(4)
    ]

    def step(k: int) -> None:
        _, _, dones, _ = env.step(actions[k % 4])
        # VMAS leaves resetting to the caller; the time limit ends every env at once.
        if bool(dones.any()):
            env.reset()

    return step


def _vector_bytes(batch: int, n: int) -> float:
    """Rough peak memory of a (b) config, both sides [bytes].

    formation_env holds float32 observations ``(B, N, 7N - 2)`` and a few float64
    per-robot and per-pair arrays; VMAS's collision step holds a dozen float32
    ``(B, N, N, 2)`` temporaries.
    """
    pairs = batch * n * n
    return 4 * batch * n * (7 * n) + 8 * 8 * pairs + 12 * 8 * pairs


def section_vector(
    batches: Sequence[int],
    ns: Sequence[int],
    rounds: int,
    seconds: float,
    vmas: bool = True,
    collide: bool = True,
    max_gb: float = 8.0,
) -> list[dict[str, Any]]:
    """(b) vector_env agent-steps/s next to VMAS on the CPU.

    Args:
        batches: batch sizes B.
        ns: team sizes N.
        rounds: interleaved rounds.
        seconds: seconds per side per round.
        vmas: include VMAS (it must be installed; torch is set to one thread).
        collide: VMAS agents collide (pairwise collision physics).
        max_gb: skip configs estimated to need more memory.

    Returns:
        One row per (N, B): ``formation_env``, ``vmas`` (agent-steps/s or None),
        ``note``, and ``breakdown``: where a formation_env step's time goes
        (:func:`speed_profile.step_breakdown`, µs per step).
    """
    if vmas:
        import torch

        torch.set_num_threads(1)
    rows = []
    for n in ns:
        for batch in batches:
            row: dict[str, Any] = {"n_agents": n, "num_envs": batch}
            if _vector_bytes(batch, n) > max_gb * 2**30:
                row.update(formation_env=None, vmas=None, note=f"over {max_gb:g} GB")
                rows.append(row)
                continue
            sides = {"formation_env": _formation_vector(batch, n)}
            if vmas:
                sides["vmas"] = _vmas_vector(batch, n, collide)
            best = _interleave(sides, rounds, seconds, min_steps=3)
            for key in ("formation_env", "vmas"):
                row[key] = best[key] * batch * n if key in best else None
            del sides
            gc.collect()
            steps = 3 if seconds == 0 else None  # the tests' tiny runs
            row["breakdown"] = speed_profile.step_breakdown(batch, n, steps, SEED)
            rows.append(row)
            _log(f"[b vector] N={n} B={batch}: {row}")
    return rows


# ------------------------------------------------------------------ (c) threads
def section_threads(
    batch: int,
    ns: Sequence[int],
    rounds: int,
    seconds: float,
    threads: int = 2,
) -> list[dict[str, Any]]:
    """(c) vector_env with ``threads`` numba threads next to one thread.

    Args:
        batch: batch size B.
        ns: team sizes N.
        rounds: interleaved rounds.
        seconds: seconds per side per round.
        threads: the thread count compared with 1.

    Returns:
        One row per N: ``threads_1``, ``threads_<k>`` (agent-steps/s).
    """
    rows = []
    for n in ns:
        sides = {
            "threads_1": _formation_vector(batch, n, 1),
            f"threads_{threads}": _formation_vector(batch, n, threads),
        }
        best = _interleave(sides, rounds, seconds, min_steps=3)
        rows.append(
            {
                "n_agents": n,
                "num_envs": batch,
                "threads": threads,
                **{k: v * batch * n for k, v in best.items()},
            }
        )
        del sides
        gc.collect()
        _log(f"[c threads] N={n} B={batch}: {rows[-1]}")
    return rows


# ------------------------------------------------------------- (d) benchmark loop
class _TimedController:
    """A controller wrapper that adds up the time spent in ``act_batch``."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.seconds = 0.0

    def reset(self, seed: int | None = None) -> None:
        if hasattr(self.controller, "reset"):
            self.controller.reset(seed=seed)

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        actions = self.controller.act_batch(obs)
        self.seconds += time.perf_counter() - start
        return actions


def _loop_stepper(
    scenario: str, batch: int, work: int, split: dict[str, float]
) -> StepFn:
    """One rollout of ``vector_field`` per call, capped at about ``work`` agent-steps.

    ``split`` accumulates the wall time of the rollouts (``total``) and of the
    controller's calls (``controller``).
    """
    from baselines.presets import vector_field
    from formation_env.rollout import rollout

    env = formation_env.vector_env(batch, autoreset=False, scenario=scenario)
    timed = _TimedController(vector_field(env))
    n = env.n_agents
    max_steps = int(np.clip(work // (batch * n), 20, env.task.max_cycles))

    def step(k: int) -> int:
        live = [0, 0]  # sum over the calls of the live envs, the last call's count

        def count(e: Any) -> None:
            live[1] = int(np.count_nonzero(~e.done))
            live[0] += live[1]

        before = timed.seconds
        start = time.perf_counter()
        rollout(timed, env, SEED + k * batch, on_step=count, max_steps=max_steps)
        split["total"] += time.perf_counter() - start
        split["controller"] += timed.seconds - before
        # A step advances the envs live before it: every count but the last.
        return (live[0] - live[1]) * n

    return step


def section_loop(
    scenarios: Sequence[str],
    batches: Sequence[int],
    rounds: int,
    seconds: float,
    work: int = 200_000,
    navground: bool = True,
) -> list[dict[str, Any]]:
    """(d) The benchmark loop (controller + env) next to navground's world.run.

    Args:
        scenarios: scenario names; navground runs at each one's N.
        batches: episodes stepped together (one row each).
        rounds: interleaved rounds.
        seconds: seconds per side per round.
        work: agent-steps per timed rollout (at least 20 steps each).
        navground: include navground (it must be installed).

    Returns:
        One row per scenario: ``n_agents``, ``by_batch`` (``{B: agent-steps/s}``),
        ``controller_share`` (``{B: fraction}``), ``best_batch``, ``loop``,
        ``navground`` (ORCA every step) and ``navground_10hz`` (ORCA every 0.1 s).
    """
    rows = []
    for scenario in scenarios:
        n = formation_env.vector_env(1, scenario=scenario).n_agents
        splits = {b: {"total": 0.0, "controller": 0.0} for b in batches}
        sides: dict[str, StepFn] = {
            f"B={b}": _loop_stepper(scenario, b, work, splits[b]) for b in batches
        }
        if navground:
            sides["navground"] = _navground_stepper(n, 0.0)
            sides["navground_10hz"] = _navground_stepper(n, 0.1)
        best = _interleave(sides, rounds, seconds, min_steps=1)
        by_batch = {b: best[f"B={b}"] for b in batches}
        top = max(by_batch, key=by_batch.get)
        rows.append(
            {
                "scenario": scenario,
                "n_agents": n,
                "by_batch": by_batch,
                "controller_share": {
                    b: s["controller"] / s["total"] if s["total"] else None
                    for b, s in splits.items()
                },
                "best_batch": top,
                "loop": by_batch[top],
                "navground": best.get("navground"),
                "navground_10hz": best.get("navground_10hz"),
            }
        )
        del sides
        gc.collect()
        _log(f"[d loop] {scenario}: {rows[-1]}")
    return rows


# --------------------------------------------------------------- (e) SB3 training
def section_train(
    total_timesteps: int, workdir: str | None = None, extra: Sequence[str] = ()
) -> dict[str, Any]:
    """(e) ``formation-train`` with its default preset, a short run, in a subprocess.

    Args:
        total_timesteps: training budget [robot-steps] (rounded up to rollouts).
        workdir: folder that holds the temporary run folder (the system's if
            ``None``).
        extra: more ``formation-train`` options (tests shrink the run with them).

    Returns:
        ``timesteps``, ``learn_s``, ``robot_steps_per_s`` (SB3's samples/s),
        ``team_steps_per_s`` (env-steps/s of the teams), ``env_share`` and the
        subprocess's ``wall_s``.
    """
    with tempfile.TemporaryDirectory(dir=workdir) as out:
        command = [
            sys.executable,
            "-c",
            "from agents.train import main; main()",
            f"--total-timesteps={total_timesteps}",
            "--eval-every=0",
            "--final-episodes=1",
            "--checkpoint-every=1000000000",
            "--no-progress-bar",
            "--no-tensorboard",
            f"--out={out}",
            *extra,
        ]
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - start
        meta = json.loads(next(Path(out).glob("*/model.json")).read_text())
    steps = int(meta["timesteps"])
    learn = float(meta["learn_wall_time_s_this_session"])
    n = int(meta["n_agents"])
    return {
        "scenario": meta["scenario"],
        "algo": meta["algo"],
        "n_agents": n,
        "num_teams": meta["train_config"]["num_teams"],
        "timesteps": steps,
        "learn_s": learn,
        "robot_steps_per_s": steps / learn if learn else None,
        "team_steps_per_s": steps / n / learn if learn else None,
        "env_share": float(meta["env_time_s"]) / learn if learn else None,
        "wall_s": wall,
    }


# -------------------------------------------------------------- (f) numba compile
COMPILE_PROBE = """
import time
start = time.perf_counter()
import numpy as np
import formation_env
imported = time.perf_counter()
env = formation_env.vector_env(4, n_agents=3)
env.reset(seed=0)
reset = time.perf_counter()
env.step(np.zeros((4, 3, 2), np.float32))
stepped = time.perf_counter()
print(imported - start, reset - imported, stepped - reset)
"""


def _probe(cache_dir: str) -> dict[str, float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", COMPILE_PROBE],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    imported, reset, step = (float(x) for x in done.stdout.split()[-3:])
    return {
        "import_s": imported,
        "reset_s": reset,
        "step_s": step,
        "total_s": imported + reset + step,
        "process_s": wall,
    }


def section_compile(warm_runs: int = 2) -> dict[str, Any]:
    """(f) Cold compile (empty numba cache) and warm start (cache filled).

    Args:
        warm_runs: warm subprocesses; the fastest is kept.

    Returns:
        ``cold`` and ``warm``: ``import_s``, ``reset_s``, ``step_s``, ``total_s``
        (the three together) and ``process_s`` (the subprocess, interpreter
        start included); ``cache_kb``: the size of the filled cache.
    """
    with tempfile.TemporaryDirectory() as cache:
        cold = _probe(cache)
        warm = min(
            (_probe(cache) for _ in range(warm_runs)), key=lambda r: r["total_s"]
        )
        size = sum(p.stat().st_size for p in Path(cache).rglob("*") if p.is_file())
    return {"cold": cold, "warm": warm, "cache_kb": size / 1024}


# ------------------------------------------------- (g) controllers in default settings
COST_PROBE = """
import json, sys, time
import numpy as np
import formation_env
names, scenario, batch, rounds, steps = json.loads(sys.argv[1])
env = formation_env.vector_env(batch, scenario=scenario)
controllers, notes = {}, {}
for name in names:
    try:
        controllers[name] = formation_env.load_controller(name, env)
    except Exception as exc:  # a controller without its extra is reported, not fatal
        notes[name] = f"{type(exc).__name__}: {exc}"
obs, _ = env.reset(seed=0)

def run(controller, k):
    global obs
    start = time.perf_counter()
    for _ in range(k):
        obs, *_ = env.step(controller.act_batch(obs))
    return k / (time.perf_counter() - start)

for c in controllers.values():
    run(c, 3)
best = dict.fromkeys(controllers, 0.0)
for _ in range(rounds):
    for name, c in controllers.items():
        best[name] = max(best[name], run(c, steps))
print(json.dumps({"rates": best, "notes": notes}))
"""


def section_controllers(
    controllers: Sequence[str] = COST_CONTROLLERS,
    scenario: str = COST_SCENARIO,
    batch: int = COST_BATCH,
    rounds: int = 3,
    steps: int = 100,
    busy: bool = True,
) -> dict[str, Any]:
    """(g) Each controller's ``act_batch`` plus ``step`` next to ``vector_field``'s.

    Runs in a fresh process without any of ``DEFAULT_THREAD_VARS`` (what a user's
    own script gets), with one other busy process beside it when ``busy``; the
    controllers are timed in interleaved rounds of ``steps`` batch-steps.

    Args:
        controllers: controller names; the first is the reference (``vector_field``).
        scenario: scenario of ``vector_env``.
        batch: its ``num_envs``.
        rounds: interleaved rounds; each figure is the best round.
        steps: batch-steps per controller per round.
        busy: start ``python -c "while True: pass"`` beside it (ended afterwards).

    Returns:
        ``rows`` (``controller``, ``batch_steps_per_s``, ``cost`` as a multiple of
        the first controller's, ``note``) and the settings, with ``busy_pid``.
    """
    env = {k: v for k, v in os.environ.items() if k not in DEFAULT_THREAD_VARS}
    spec = json.dumps([list(controllers), scenario, batch, rounds, steps])
    hog = None
    if busy:
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        done = subprocess.run(
            [sys.executable, "-c", COST_PROBE, spec],
            env=env, check=True, capture_output=True, text=True,
        )  # fmt: skip
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    out = json.loads(done.stdout.strip().splitlines()[-1])
    rates, notes = out["rates"], out["notes"]
    reference = rates.get(controllers[0])
    rows = []
    for name in controllers:
        rate = rates.get(name)
        cost = reference / rate if rate and reference else None
        rows.append(
            {"controller": name, "batch_steps_per_s": rate, "cost": cost,
             "note": notes.get(name)}
        )  # fmt: skip
    return {
        "scenario": scenario, "num_envs": batch, "rounds": rounds, "steps": steps,
        "busy": busy, "busy_pid": hog.pid if hog else None, "rows": rows,
    }  # fmt: skip


# ---------------------------------------------------------------------- reporting
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def load() -> dict[str, Any]:
    """The machine's load averages now (1, 5, 15 min) and ``uptime``'s line."""
    try:
        averages = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        averages = None
    try:
        line = subprocess.run(
            ["uptime"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        line = ""
    return {"loadavg": averages, "uptime": line}


PEERS = ("mpe2", "vmas", "navground", "torch", "numba", "numpy", "pettingzoo")


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, Python and the versions of the peers."""
    import numba

    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_available_gb": _memory_gb(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "formation_env": formation_env.__version__,
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        **{name: _version(name) for name in PEERS},
    }


def _fmt(rate: float | None) -> str:
    if rate is None:
        return "-"
    if rate >= 1e6:
        return f"{rate / 1e6:.2f} M"
    if rate >= 1e4:
        return f"{rate / 1e3:.0f} k"
    if rate >= 1e3:
        return f"{rate / 1e3:.1f} k"
    return f"{rate:.0f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if not a or not b else f"{a / b:.2g}x" if a / b < 10 else f"{a / b:.0f}x"


def _verdict(a: float | None, b: float | None, target: float | None) -> str:
    if target is None:
        return ""
    if not a or not b:
        return f">= {target:g}x: not measured"
    return f">= {target:g}x: {'met' if a / b >= target else 'missed'}"


def _md_header(result: dict[str, Any]) -> list[str]:
    m, s = result["machine"], result["settings"]
    peers = ", ".join(f"{k} {m[k]}" for k in PEERS if m.get(k))
    before, after = s["load_before"], s["load_after"]
    return [
        f"Command: `{s['command']}`",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['os']}; Python {m['python']}, "
        f"formation_env {m['formation_env']}, {peers}.",
        f"Load averages (1, 5, 15 min): {before['loadavg']} before, "
        f"{after['loadavg']} after. One thread per side, {s['rounds']} interleaved "
        f"rounds of {s['seconds']:g} s, best round; {s['wall_s']:.0f} s in all.",
    ]


def _md_parallel(rows: list[dict[str, Any]], module: str | None) -> list[str]:
    out = [
        "",
        f"(a) ParallelEnv (PettingZoo dict API, random actions) vs MPE2 "
        f"`{module or 'simple_spread'}`, steps/s:",
        "",
        "| N | formation_env | MPE2 | ratio | target |",
        "|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        ours, peer = r["formation_env"], r["mpe2"]
        goal = _verdict(ours, peer, TARGETS["parallel"].get(r["n_agents"]))
        out.append(
            f"| {r['n_agents']} | {_fmt(ours)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {goal} |"
        )
    return out


def _md_vector(rows: list[dict[str, Any]], collide: bool) -> list[str]:
    state = "on" if collide else "off"
    out = [
        "",
        f"(b) `vector_env` vs VMAS CPU (DiffDrive agents, collisions {state}), "
        "agent-steps/s (B x N x steps/s):",
        "",
        "| N | B | formation_env | VMAS | ratio | target |",
        "|---:|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        ours, peer = r["formation_env"], r["vmas"]
        target = TARGETS["vector"].get((r["num_envs"], r["n_agents"]))
        goal = r.get("note") or _verdict(ours, peer, target)
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {_fmt(ours)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {goal} |"
        )
    return out


def _md_breakdown(rows: list[dict[str, Any]]) -> list[str]:
    rows = [r for r in rows if r.get("breakdown")]
    if not rows:
        return []
    names = speed_profile.PARTS
    out = [
        "",
        "(b) where a `vector_env` step's time goes, µs per step (compiled kernels as "
        "profiled, infos and Python the rest of the plain step time):",
        "",
        "| N | B | step | " + " | ".join(names) + " | kernels' share |",
        "|---:|---:|---:|" + "---:|" * len(names) + "---:|",
    ]
    for r in rows:
        part = r["breakdown"]
        compiled = part["dynamics"] + part["finite"] + part["task"]
        share = compiled / part["step_us"] if part["step_us"] > 0 else 0.0
        cells = " | ".join(f"{part[k]:.1f}" for k in names)
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {part['step_us']:.1f} | {cells} "
            f"| {share:.0%} |"
        )
    return out


def _md_threads(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    k = rows[0]["threads"]
    out = [
        "",
        f"(c) `vector_env(B, num_threads={k})` vs `num_threads=1`, agent-steps/s:",
        "",
        f"| N | B | 1 thread | {k} threads | speed-up | target |",
        "|---:|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        one, many = r["threads_1"], r[f"threads_{k}"]
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {_fmt(one)} | {_fmt(many)} | "
            f"{_ratio(many, one)} | {_verdict(many, one, TARGETS['threads'])} |"
        )
    return out


def _md_loop(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    out = [
        "",
        "(d) The benchmark loop (`vector_field` + env through `rollout`, one "
        "process) vs navground `world.run` (2WDiff agents, ORCA), agent-steps/s:",
        "",
        "| scenario | N | loop (best B) | navground, ORCA every step | ratio | "
        "target | navground, ORCA at 10 Hz | ratio |",
        "|:---|---:|---:|---:|---:|:---|---:|---:|",
    ]
    for r in rows:
        ours, peer, slow = r["loop"], r["navground"], r["navground_10hz"]
        out.append(
            f"| {r['scenario']} | {r['n_agents']} | {_fmt(ours)} (B = "
            f"{r['best_batch']}) | {_fmt(peer)} | {_ratio(ours, peer)} | "
            f"{_verdict(ours, peer, TARGETS['loop'])} | {_fmt(slow)} | "
            f"{_ratio(ours, slow)} |"
        )
    batches = list(rows[0]["by_batch"])
    out += [
        "",
        "The loop by batch size B (episodes stepped together), agent-steps/s, and "
        "the controller's share of the loop's time:",
        "",
        "| scenario | " + " | ".join(f"B = {b}" for b in batches) + " |",
        "|:---|" + "---:|" * len(batches),
    ]
    for r in rows:
        cells = []
        for b in batches:
            share = r["controller_share"][b]
            part = f" ({share:.0%})" if share is not None else ""
            cells.append(f"{_fmt(r['by_batch'][b])}{part}")
        out.append(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    return out


def _md_train(train: dict[str, Any] | None) -> list[str]:
    if not train:
        return []
    return [
        "",
        f"(e) `formation-train` ({train['scenario']} {train['algo']}, "
        f"{train['num_teams']} teams of {train['n_agents']}, "
        f"{train['timesteps']} robot-steps): "
        f"{_fmt(train['robot_steps_per_s'])} robot-steps/s (SB3's samples/s), "
        f"{_fmt(train['team_steps_per_s'])} team env-steps/s over "
        f"{train['learn_s']:.1f} s of learning; the env's share "
        f"{train['env_share']:.0%}.",
    ]


def _md_compile(comp: dict[str, Any] | None) -> list[str]:
    if not comp:
        return []
    out = [
        "",
        "(f) numba compile: `import formation_env`, `vector_env(4).reset()`, one "
        "`step()`, in a fresh process, with an empty and with a filled "
        f"`NUMBA_CACHE_DIR` ({comp['cache_kb']:.0f} kB filled), seconds:",
        "",
        "| start | import | reset | step | together | whole process |",
        "|:---|---:|---:|---:|---:|---:|",
    ]
    for key, label in (("cold", "cold (empty cache)"), ("warm", "warm (cache)")):
        c = comp[key]
        out.append(
            f"| {label} | {c['import_s']:.2f} | {c['reset_s']:.2f} | "
            f"{c['step_s']:.2f} | {c['total_s']:.2f} | {c['process_s']:.2f} |"
        )
    return out


def _md_controllers(cost: dict[str, Any] | None) -> list[str]:
    if not cost:
        return []
    beside = "one other busy process beside it" if cost["busy"] else "no other load"
    out = [
        "",
        f"(g) Controllers in default settings (no thread variables, {beside}): "
        f"`act_batch` + `step` of `vector_env({cost['num_envs']}, "
        f'scenario="{cost["scenario"]}")`, batch-steps/s, best of '
        f"{cost['rounds']} interleaved rounds:",
        "",
        "| controller | batch-steps/s | cost vs first | target |",
        "|:---|---:|---:|:---|",
    ]
    limit = TARGETS["controllers"]
    for r in cost["rows"]:
        c = r["cost"]
        verdict = (
            "-" if c is None else f"<= {limit:g}x: {'met' if c <= limit else 'missed'}"
        )
        ratio = "-" if c is None else f"{c:.2f}x"
        note = f" ({r['note']})" if r["note"] else ""
        out.append(
            f"| {r['controller']}{note} | {_fmt(r['batch_steps_per_s'])} | {ratio} | "
            f"{verdict} |"
        )
    return out


def markdown(result: dict[str, Any]) -> str:
    """The run as Markdown: command and machine, then one table per section."""
    s = result["settings"]
    out = _md_header(result)
    if result.get("parallel"):
        out += _md_parallel(result["parallel"], s.get("mpe_module"))
    if result.get("vector"):
        out += _md_vector(result["vector"], s["vmas_collide"])
        out += _md_breakdown(result["vector"])
    out += _md_threads(result.get("threads", []))
    out += _md_loop(result.get("loop", []))
    out += _md_train(result.get("train"))
    out += _md_compile(result.get("compile"))
    out += _md_controllers(result.get("controllers"))
    return "\n".join(out)


# --------------------------------------------------------------------------- main
def _peers(args: argparse.Namespace) -> dict[str, bool]:
    """Which peers run: installed and not switched off."""
    use = {}
    for name, off in (
        ("mpe2", args.no_mpe),
        ("vmas", args.no_vmas),
        ("navground", args.no_navground),
    ):
        use[name] = not off and have_peer(name)
        if not off and not use[name]:
            _log(
                f"{name} is not installed: its columns are skipped (pip install {name})"
            )
    return use


def _settings(args: argparse.Namespace, use: dict[str, bool]) -> dict[str, Any]:
    return {
        "rounds": args.rounds,
        "seconds": args.seconds,
        "max_cycles": MAX_CYCLES,
        "dt": DT,
        "seed": SEED,
        "vmas_collide": args.vmas_collide,
        "mpe_module": mpe_spread_module().__name__ if use["mpe2"] else None,
        "peers": use,
        "command": " ".join(["python", "benchmarks/speed.py", *sys.argv[1:]]),
        "load_before": load(),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run the selected sections; print progress to stderr; return the results."""
    use = _peers(args)
    result: dict[str, Any] = {"machine": machine_info()}
    result["settings"] = _settings(args, use)
    start = time.perf_counter()
    r, sec, want = args.rounds, args.seconds, args.sections
    if "a" in want:
        result["parallel"] = section_parallel(PARALLEL_N, r, sec, use["mpe2"])
    if "b" in want:
        result["vector"] = section_vector(
            args.batches, VECTOR_N, r, sec, use["vmas"], args.vmas_collide, args.max_gb
        )
    if "c" in want:
        result["threads"] = section_threads(args.threads_batch, VECTOR_N, r, sec)
    if "d" in want:
        result["loop"] = section_loop(
            LOOP_SCENARIOS, args.loop_batches, r, sec, args.loop_work, use["navground"]
        )
    if "e" in want:
        result["train"] = section_train(args.train_timesteps)
        _log(f"[e train] {result['train']}")
    if "f" in want:
        result["compile"] = section_compile()
        _log(f"[f compile] {result['compile']}")
    if "g" in want:
        result["controllers"] = section_controllers(rounds=r, steps=args.cost_steps)
        _log(f"[g controllers] {result['controllers']['rows']}")
    result["settings"]["wall_s"] = time.perf_counter() - start
    result["settings"]["load_after"] = load()
    return result


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add = parser.add_argument
    add("--quick", action="store_true", help="short rounds and sizes (about 1 min)")
    add("--json", metavar="PATH", help="also write the results as JSON")
    add("--rounds", type=int, default=None, help="interleaved rounds (3; quick 1)")
    add("--seconds", type=float, default=None, help="s per side per round (1.5)")
    add("--sections", default="abcdefg", help="sections to run (default abcdefg)")
    add("--max-gb", type=float, default=None, help="memory bound of (b) configs")
    add("--no-mpe", action="store_true", help="skip MPE2")
    add("--no-vmas", action="store_true", help="skip VMAS")
    add("--no-navground", action="store_true", help="skip navground")
    add(
        "--no-vmas-collide",
        dest="vmas_collide",
        action="store_false",
        help="turn off VMAS's pairwise collision physics (on by default)",
    )
    return parser


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Parse the arguments, run, print the Markdown and write the JSON."""
    args = _parser().parse_args(argv)
    if args.rounds is None:
        args.rounds = 1 if args.quick else 3
    if args.seconds is None:
        args.seconds = 0.3 if args.quick else 1.5
    if args.max_gb is None:
        available = _memory_gb()
        args.max_gb = 0.5 * available if available else 4.0
    args.batches = VECTOR_BATCH
    args.threads_batch = THREADS_BATCH
    args.loop_batches = LOOP_BATCH_QUICK if args.quick else LOOP_BATCH
    args.loop_work = 50_000 if args.quick else 200_000
    args.train_timesteps = 40_000 if args.quick else 200_000
    args.cost_steps = 30 if args.quick else 100
    result = run(args)
    print(markdown(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2, default=str)
        _log(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
