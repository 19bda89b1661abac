"""Sections (e) to (g) of ``benchmarks/speed.py``: each runs in fresh subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from speed_common import (
    COST_BATCH,
    COST_CONTROLLERS,
    COST_SCENARIO,
    DEFAULT_THREAD_VARS,
)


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


# ------------------------------------------------ (d) the benchmark as users run it
BENCH_EPISODES = 32
"""Episodes of the ``formation-bench`` run that section (d) times."""


def bench_rate(scenario: str, episodes: int = BENCH_EPISODES) -> float | None:
    """``vector_field``'s agent-steps/s in ``formation-bench``, as a user reads it.

    Runs ``formation-bench --controllers vector_field --scenarios SCENARIO
    --episodes 32 --workers 1 --no-plots`` (the benchmark's own code, in-process
    API) into a temporary folder and returns ``steps_per_s x N`` of its
    ``summary.json`` (the row's environment steps over its stepping time).
    """
    from formation_env.bench import BenchConfig, ControllerSpec, run_benchmark

    config = BenchConfig(
        controllers=(ControllerSpec("vector_field", "vector_field"),),
        scenarios=(scenario,),
        episodes=episodes,
    )
    with tempfile.TemporaryDirectory() as folder:
        result = run_benchmark(
            config, Path(folder) / "bench", workers=1, plots=False, progress=False
        )
        summary = json.loads((Path(folder) / "bench" / "summary.json").read_text())
    del result
    row = summary["rows"][0]
    rate = row.get("steps_per_s")
    return rate * row["n_agents"] if rate else None
