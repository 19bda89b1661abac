"""Speed benchmark: formation_env next to MPE2 and VMAS, interleaved, on one machine.

Two comparisons, each printed as a Markdown table with ratios:

(a) ``formation_env.parallel_env(n_agents=N)`` steps per second through the PettingZoo
    dict API (random actions from a fixed seed) next to MPE2's
    ``simple_spread_v3.parallel_env(N=N, continuous_actions=True)``, N = 3, 10, 30.
(b) ``formation_env.vector_env(num_envs, n_agents=N)`` agent-steps per second
    (``num_envs * N * steps/s``) next to VMAS on the CPU with one torch thread, in a
    minimal scenario written here: N agents with VMAS's ``DiffDrive`` dynamics, no
    sensors, a trivial observation (own position, velocity, heading) and zero reward,
    at the same batch and N. The VMAS side therefore does less task work than
    formation_env (which computes all pairwise distances, the formation metrics,
    rewards and a full observation every step), so the ratio is conservative.

The two sides alternate in rounds (A, B, A, B, ...) so that drifts of the machine
(frequency scaling, other load) hit both alike; each figure is the best round.
Episodes that end are reset inside the timed loop (formation_env's vector env resets
finished environments itself), as they would be in training. Both sides run with
``dt = 0.01 s``, the same episode length and one thread each.

mpe2 and vmas are optional peers of this script, not dependencies of the package; a
missing one is skipped with a message. Run from the repository root::

    python benchmarks/speed.py             # full run, a few minutes
    python benchmarks/speed.py --quick     # about a minute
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
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from importlib import metadata  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import formation_env  # noqa: E402

PARALLEL_N = (3, 10, 30)
VECTOR_N = (3, 10, 30)
VECTOR_BATCH = (1, 64, 1024, 8192)
MAX_CYCLES = 1000
"""Episode length [steps] of both sides; episodes that end are reset while timed."""
DT = 0.01
"""Sample period [s] of both sides (formation_env's default, the paper's 100 Hz)."""
SEED = 0
TARGET_MPE = {3: 10.0, 30: 50.0}
TARGET_VMAS = 5.0


# ---------------------------------------------------------------------------- timing
def _time(
    step: Callable[[int], None], seconds: float, min_steps: int
) -> tuple[float, int]:
    """Call ``step(k)`` for ``k = 0, 1, ...`` for about ``seconds``; return steps/s."""
    step(0)  # warm-up: first-call allocations and caches
    count = 0
    start = time.perf_counter()
    elapsed = 0.0
    while elapsed < seconds or count < min_steps:
        step(count)
        count += 1
        elapsed = time.perf_counter() - start
    return count / elapsed, count


def _interleave(
    sides: dict[str, Callable[[int], None]], rounds: int, seconds: float, min_steps: int
) -> dict[str, float]:
    """Best steps/s of each side over ``rounds`` alternating rounds."""
    best = dict.fromkeys(sides, 0.0)
    for _ in range(rounds):
        for name, step in sides.items():
            gc.collect()
            rate, _ = _time(step, seconds, min_steps)
            best[name] = max(best[name], rate)
    return best


# ------------------------------------------------------------------ (a) dict API
def _dict_stepper(env: Any) -> Callable[[int], None]:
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


def _formation_parallel(n: int) -> Callable[[int], None]:
    return _dict_stepper(
        formation_env.parallel_env(n_agents=n, max_cycles=MAX_CYCLES, dt=DT)
    )


def _mpe_parallel(n: int) -> Callable[[int], None]:
    from mpe2 import simple_spread_v3

    return _dict_stepper(
        simple_spread_v3.parallel_env(
            N=n, continuous_actions=True, max_cycles=MAX_CYCLES
        )
    )


# ------------------------------------------------------------- (b) batched arrays
def _formation_vector(batch: int, n: int) -> Callable[[int], None]:
    env = formation_env.vector_env(batch, n_agents=n, max_cycles=MAX_CYCLES, dt=DT)
    env.reset(seed=SEED)
    rng = np.random.default_rng(SEED)
    actions = [rng.uniform(-1, 1, (batch, n, 2)).astype(np.float32) for _ in range(4)]

    def step(k: int) -> None:
        env.step(actions[k % 4])

    return step


def _vmas_scenario_class() -> type:
    """A minimal VMAS scenario: N differential-drive agents, nothing else."""
    import torch
    from vmas.simulator.core import Agent, Sphere, World
    from vmas.simulator.dynamics.diff_drive import DiffDrive
    from vmas.simulator.scenario import BaseScenario

    class DiffDriveTeam(BaseScenario):
        """N agents with VMAS's ``DiffDrive``; trivial observation, zero reward."""

        def make_world(self, batch_dim: int, device: Any, **kwargs: Any) -> World:
            n_agents = kwargs.pop("n_agents", 3)
            collide = kwargs.pop("collide", False)
            if kwargs:
                raise ValueError(f"unknown scenario kwargs {sorted(kwargs)}")
            world = World(batch_dim, device, dt=DT, substeps=1)
            for i in range(n_agents):
                world.add_agent(
                    Agent(
                        name=f"robot_{i}",
                        shape=Sphere(radius=0.0375),  # formation_env's body radius
                        collide=collide,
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


def _vmas_vector(batch: int, n: int, collide: bool) -> Callable[[int], None]:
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


def _formation_vector_bytes(batch: int, n: int) -> float:
    """Rough peak memory of one vector_env step [bytes] (pairwise arrays dominate)."""
    pairs = batch * n * max(n - 1, 1)
    # About a dozen float64 (b, n, n-1, 2)-sized temporaries at the peak, plus the
    # per-episode speed history (b, max_cycles) float32.
    return 12 * 16 * pairs + 4 * batch * MAX_CYCLES


# ---------------------------------------------------------------------- reporting
def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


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


def machine_info() -> dict[str, Any]:
    """CPU, cores, memory and library versions of this run."""
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_available_gb": _memory_gb(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "formation_env": formation_env.__version__,
        "pettingzoo": _version("pettingzoo"),
        "mpe2": _version("mpe2"),
        "vmas": _version("vmas"),
        "torch": _version("torch"),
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
    return "-" if not a or not b else f"{a / b:.1f}x"


def markdown(result: dict[str, Any]) -> str:
    """The run as Markdown: machine, then one table per comparison."""
    m = result["machine"]
    s = result["settings"]
    out = [
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy "
        f"{m['numpy']}, torch {m['torch']}, mpe2 {m['mpe2']}, vmas {m['vmas']}; one "
        f"thread per side. {s['rounds']} interleaved rounds of {s['seconds']:g} s, "
        f"best round.",
        "",
        "ParallelEnv (PettingZoo dict API, random actions), steps/s:",
        "",
        "| N | formation_env | MPE2 simple_spread | ratio | target |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in result["parallel"]:
        target = TARGET_MPE.get(row["n_agents"])
        goal = f">= {target:g}x" if target else ""
        ours, peer = row["formation_env"], row["mpe2"]
        out.append(
            f"| {row['n_agents']} | {_fmt(ours)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {goal} |"
        )
    collide = " (collisions on)" if s["vmas_collide"] else ""
    out += [
        "",
        f"vector_env vs VMAS on CPU{collide} (DiffDrive agents), agent-steps/s "
        f"(num_envs x N x steps/s); target >= {TARGET_VMAS:g}x:",
        "",
        "| N | num_envs | formation_env | VMAS (CPU) | ratio |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in result["vector"]:
        note = f" ({row['note']})" if row.get("note") else ""
        out.append(
            f"| {row['n_agents']} | {row['num_envs']} | {_fmt(row['formation_env'])} | "
            f"{_fmt(row['vmas'])} | {_ratio(row['formation_env'], row['vmas'])}{note} |"
        )
    return "\n".join(out)


# --------------------------------------------------------------------------- main
def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run both comparisons; print progress to stderr; return the results."""
    have_mpe = not args.no_mpe and _version("mpe2") is not None
    have_vmas = not args.no_vmas and _version("vmas") is not None
    if not have_mpe and not args.no_mpe:
        print(
            "mpe2 is not installed: MPE2 columns skipped (pip install mpe2)",
            file=sys.stderr,
        )
    if not have_vmas and not args.no_vmas:
        print(
            "vmas is not installed: VMAS columns skipped (pip install vmas)",
            file=sys.stderr,
        )
    if have_vmas:
        import torch

        torch.set_num_threads(1)
    rounds, seconds = args.rounds, args.seconds
    result: dict[str, Any] = {
        "machine": machine_info(),
        "settings": {
            "rounds": rounds,
            "seconds": seconds,
            "max_cycles": MAX_CYCLES,
            "dt": DT,
            "seed": SEED,
            "vmas_collide": args.vmas_collide,
            "command": " ".join(["python", "benchmarks/speed.py", *sys.argv[1:]]),
        },
        "parallel": [],
        "vector": [],
    }
    start = time.perf_counter()

    for n in PARALLEL_N:
        sides = {"formation_env": _formation_parallel(n)}
        if have_mpe:
            sides["mpe2"] = _mpe_parallel(n)
        best = _interleave(sides, rounds, seconds, min_steps=5)
        row = {
            "n_agents": n,
            "formation_env": best["formation_env"],
            "mpe2": best.get("mpe2"),
        }
        result["parallel"].append(row)
        print(
            f"[parallel] N={n}: {row}  ({time.perf_counter() - start:.0f} s)",
            file=sys.stderr,
        )

    limit = args.max_gb * 2**30
    for n in VECTOR_N:
        for batch in args.batches:
            row: dict[str, Any] = {"n_agents": n, "num_envs": batch}
            if _formation_vector_bytes(batch, n) > limit:
                row.update(
                    formation_env=None,
                    vmas=None,
                    note=f"skipped: over {args.max_gb:g} GB",
                )
                result["vector"].append(row)
                print(f"[vector] N={n} B={batch}: skipped (memory)", file=sys.stderr)
                continue
            sides = {"formation_env": _formation_vector(batch, n)}
            if have_vmas:
                sides["vmas"] = _vmas_vector(batch, n, args.vmas_collide)
            best = _interleave(sides, rounds, seconds, min_steps=3)
            row["formation_env"] = best["formation_env"] * batch * n
            row["vmas"] = best["vmas"] * batch * n if "vmas" in best else None
            result["vector"].append(row)
            del sides
            gc.collect()
            elapsed = time.perf_counter() - start
            print(
                f"[vector] N={n} B={batch}: {row}  ({elapsed:.0f} s)", file=sys.stderr
            )
    result["settings"]["wall_s"] = time.perf_counter() - start
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="one short round per config"
    )
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument(
        "--rounds", type=int, default=None, help="interleaved rounds (3)"
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="seconds per side per round (1.5)"
    )
    parser.add_argument(
        "--max-gb",
        type=float,
        default=None,
        help="skip vector configs whose formation_env step would need more memory "
        "(default: half the available memory)",
    )
    parser.add_argument("--no-mpe", action="store_true", help="skip MPE2")
    parser.add_argument("--no-vmas", action="store_true", help="skip VMAS")
    parser.add_argument(
        "--vmas-collide",
        action="store_true",
        help="turn on VMAS's pairwise collisions (off by default: a minimal scenario)",
    )
    args = parser.parse_args(argv)
    if args.rounds is None:
        args.rounds = 1 if args.quick else 3
    if args.seconds is None:
        args.seconds = 0.4 if args.quick else 1.5
    if args.max_gb is None:
        available = _memory_gb()
        args.max_gb = 0.5 * available if available else 4.0
    args.batches = VECTOR_BATCH
    result = run(args)
    text = markdown(result)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
        print(f"\nwrote {args.json}", file=sys.stderr)


if __name__ == "__main__":
    main()
