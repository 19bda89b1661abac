"""Per-step inference time of an exported policy: onnxruntime against torch.

    python benchmarks/onnx_speed.py                          # mix_residual_ppo, crowd30
    python benchmarks/onnx_speed.py --model mix_ppo --scenario swap --num-envs 64

Both run one thread (``torch.set_num_threads(1)``, onnxruntime's intra-op threads 1) on
the same observations of ``vector_env(num_envs, scenario=...)`` (collected by stepping
the torch controller), timed two ways: the whole controller step (``act_batch``:
k-nearest conversion, residual base, network, composition) and the network alone
(``act_input`` on a precomputed policy input). Prints CPU milliseconds per step (the
fastest of ``--repeats`` interleaved rounds) and the ratio torch / onnxruntime, plus the
largest action gap.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _observations(controller, env, count: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(count):
        out.append(obs)
        for _ in range(20):
            obs, *_ = env.step(controller.act_batch(obs))
    return out


def _per_step_ms(steps: dict, repeats: int) -> dict:
    """Fastest round of each timed step, rounds interleaved [CPU ms per step].

    CPU time of the process (both runtimes compute in the calling thread), not wall
    time: on a shared machine the wall clock also counts the time spent waiting for a
    core. Interleaving and the minimum keep a burst of load from favouring one runtime.
    """
    for step, batches in steps.values():
        step(batches[0])  # warm-up: first-call allocations, lazy initialisation
    best = dict.fromkeys(steps, float("inf"))
    for _ in range(repeats):
        for label, (step, batches) in steps.items():
            start = time.process_time()
            for batch in batches:
                step(batch)
            elapsed = (time.process_time() - start) / len(batches)
            best[label] = min(best[label], 1e3 * elapsed)
    return best


def main() -> None:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="mix_residual_ppo")
    parser.add_argument("--scenario", default="crowd30")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=20, help="observation batches")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--onnx", help="an exported file (default: export now)")
    args = parser.parse_args()

    import torch

    import formation_env
    from agents.controller import LearnedController
    from agents.export import export_onnx
    from agents.onnx_policy import OnnxController
    from agents.presets import PRETRAINED_DIR

    torch.set_num_threads(1)
    source = PRETRAINED_DIR / f"{args.model}.zip"
    with tempfile.TemporaryDirectory() as folder:
        path = Path(args.onnx or export_onnx(source, Path(folder) / "policy.onnx"))
        env = formation_env.vector_env(args.num_envs, scenario=args.scenario)
        torch_controller = LearnedController(env, source)
        onnx_controller = OnnxController(env, path, threads=1)
        batches = _observations(torch_controller, env, args.steps)
        inputs = [torch_controller.policy_input(obs) for obs in batches]
        gap = max(
            float(
                np.abs(
                    onnx_controller.act_batch(o) - torch_controller.act_batch(o)
                ).max()
            )
            for o in batches
        )
        controllers = {"torch": torch_controller, "onnxruntime": onnx_controller}
        steps = {}
        for label, c in controllers.items():
            steps[(label, "act_batch")] = (c.act_batch, batches)
            steps[(label, "network")] = (lambda x, c=c: c.act_input(*x), inputs)
        best = _per_step_ms(steps, args.repeats)
    rows = [
        (label, best[(label, "act_batch")], best[(label, "network")])
        for label in controllers
    ]
    n = batches[0].shape[1]
    print(
        f"{args.model} on vector_env({args.num_envs}, scenario={args.scenario!r}): "
        f"{args.num_envs * n} robot rows per step, one thread each"
    )
    print(
        f"{'runtime':<12} {'act_batch [CPU ms/step]':>24} {'network [CPU ms/step]':>22}"
    )
    for label, whole, network in rows:
        print(f"{label:<12} {whole:>24.3f} {network:>22.3f}")
    (_, t_whole, t_net), (_, o_whole, o_net) = rows
    print(
        f"ratio torch / onnxruntime: act_batch {t_whole / o_whole:.2f}x, network "
        f"{t_net / o_net:.2f}x; largest action gap {gap:.2e}"
    )


if __name__ == "__main__":
    main()
