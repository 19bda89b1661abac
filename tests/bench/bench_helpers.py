"""Tiny controllers for the benchmark tests (they need no baselines)."""

from __future__ import annotations

import numpy as np

from formation_env.policy import BatchController


class Proportional(BatchController):
    """Front-point velocity proportional to the formation error; no avoidance."""

    name = "proportional"

    def __init__(self, env_or_task, gain: float = 2.0) -> None:
        super().__init__(env_or_task)
        self.gain = float(gain)
        self.params = {"gain": self.gain}

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        error = self.layout.get(observations, "formation_error")  # (B, n, 2) [m]
        return np.clip(self.gain * error / self.task.u_max, -1.0, 1.0)


class Repulsive(Proportional):
    """Proportional plus a push away from robots closer than 1.5 d."""

    name = "repulsive"

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        error = self.layout.get(observations, "formation_error")
        rel = self.layout.get(observations, "relative_positions")  # (B, n, n-1, 2)
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        d = self.task.d
        push = np.where(
            dist < 1.5 * d, -rel / np.maximum(dist, 1e-9) * (1.5 * d - dist), 0.0
        )
        command = self.gain * error + 4.0 * push.sum(axis=2)
        return np.clip(command / self.task.u_max, -1.0, 1.0)


class Exploding(Proportional):
    """Raises after a few steps (a controller bug)."""

    name = "exploding"

    def __init__(self, env_or_task, after: int = 5, **kwargs) -> None:
        super().__init__(env_or_task, **kwargs)
        self.after = after
        self.calls = 0

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls > self.after:
            raise RuntimeError("controller bug")
        return super().act_batch(observations)


def broken_factory(env_or_task, **params):
    """Fails at construction."""
    raise RuntimeError("cannot build")


class Crashing(Proportional):
    """Kills its own process (a segfault in native code, say) on its first step."""

    name = "crashing"

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        import os

        os._exit(3)


class PidRecorder(Proportional):
    """Writes its process id into ``pid_dir`` and steps slowly (a long chunk)."""

    name = "pid_recorder"

    def __init__(self, env_or_task, pid_dir: str = "", delay: float = 0.05, **kwargs):
        super().__init__(env_or_task, **kwargs)
        import os
        from pathlib import Path

        self.delay = float(delay)
        self.params = {"delay": self.delay}
        if pid_dir:
            Path(pid_dir, str(os.getpid())).touch()

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        import time

        time.sleep(self.delay)
        return super().act_batch(observations)


class WithModel(Proportional):
    """Says it loaded a model file, as learned controllers do (``params["model"]``)."""

    name = "with_model"

    def __init__(self, env_or_task, model: str = "", **kwargs) -> None:
        super().__init__(env_or_task, **kwargs)
        self.params = {**self.params, "model": model}


class Segfaulting(Proportional):
    """Dies of a segmentation fault (SIGSEGV) on its first step, as native code may."""

    name = "segfaulting"

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        import os
        import signal

        os.kill(os.getpid(), signal.SIGSEGV)
        return super().act_batch(observations)


class Exiting(Proportional):
    """Calls ``sys.exit(3)`` on its first step."""

    name = "exiting"

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        import sys

        sys.exit(3)
