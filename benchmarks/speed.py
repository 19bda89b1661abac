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
    zero reward, at the same B and N. Beside each rate, where a formation_env step's
    time goes: the dynamics kernel, the finite check, the task kernel, the infos
    and the rest of Python, in µs per step.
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

The script's parts sit beside it: ``speed_common.py`` (sizes, targets, timing),
``speed_peers.py`` (MPE2, navground, the VMAS scenario), ``speed_profile.py`` (where
a ``vector_env`` step's time goes, section (b)), ``speed_probes.py`` (sections (e)
to (g), in subprocesses) and ``speed_report.py`` (the machine and the Markdown).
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
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import formation_env  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling modules below
import speed_profile  # noqa: E402
from speed_common import (  # noqa: E402,F401  (re-exported: the tests read them here)
    DT,
    LOOP_BATCH,
    LOOP_BATCH_QUICK,
    LOOP_SCENARIOS,
    MAX_CYCLES,
    PARALLEL_N,
    SEED,
    TARGETS,
    THREADS_BATCH,
    VECTOR_BATCH,
    VECTOR_N,
    StepFn,
    _interleave,
    _log,
    have_peer,
)
from speed_peers import (  # noqa: E402,F401
    _navground_stepper,
    _vmas_vector,
    mpe_spread_module,
    navground_world,
)
from speed_probes import (  # noqa: E402,F401
    bench_rate,
    section_compile,
    section_controllers,
    section_train,
)
from speed_report import (  # noqa: E402,F401
    _md_breakdown,
    _md_controllers,
    _memory_gb,
    load,
    machine_info,
    markdown,
)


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
            tiny = seconds == 0  # the tests' runs
            row["breakdown"] = speed_profile.step_breakdown(
                batch, n, 3 if tiny else None, SEED, rounds=1 if tiny else rounds
            )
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
                "wake": speed_profile.wake_cost(batch, n, threads),
            }
        )
        del sides
        gc.collect()
        _log(f"[c threads] N={n} B={batch}: {rows[-1]}")
    return rows


# ------------------------------------------------------------- (d) benchmark loop
def _loop_stepper(
    scenario: str, batch: int, work: int, split: dict[str, float]
) -> StepFn:
    """One rollout of ``vector_field`` per call, capped at about ``work`` agent-steps.

    The rollout is the one users get: the law and the env in one compiled loop
    (:mod:`formation_env.fused`), so the controller's share of the time is not
    separable; ``split`` accumulates the rollouts' wall time (``total``).
    """
    from baselines.presets import vector_field
    from formation_env.rollout import rollout

    env = formation_env.vector_env(batch, autoreset=False, scenario=scenario)
    controller = vector_field(env)
    n = env.n_agents
    max_steps = int(np.clip(work // (batch * n), 20, env.task.max_cycles))

    def step(k: int) -> int:
        start = time.perf_counter()
        episodes = rollout(controller, env, SEED + k * batch, max_steps=max_steps)
        split["total"] += time.perf_counter() - start
        # A finished episode ran its length, a stopped one every step.
        return n * sum(int(e.metrics.get("length", max_steps)) for e in episodes)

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
        best, bench = dict.fromkeys(sides, 0.0), 0.0
        for _ in range(rounds):  # the benchmark run between the rounds of the others
            for name, rate in _interleave(sides, 1, seconds, min_steps=1).items():
                best[name] = max(best[name], rate)
            bench = max(bench, bench_rate(scenario) or 0.0)
        by_batch = {b: best[f"B={b}"] for b in batches}
        top = max(by_batch, key=by_batch.get)
        rows.append(
            {
                "scenario": scenario,
                "n_agents": n,
                "by_batch": by_batch,
                "controller_share": dict.fromkeys(batches),
                "best_batch": top,
                "loop": by_batch[top],
                "bench": bench or None,
                "navground": best.get("navground"),
                "navground_10hz": best.get("navground_10hz"),
            }
        )
        del sides
        gc.collect()
        _log(f"[d loop] {scenario}: {rows[-1]}")
    return rows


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
