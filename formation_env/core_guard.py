"""The guarded path of the batched core: a step that runs user code commits or undoes.

Our own kernels and hooks cannot fail once the actions are valid; user code (a
registered dynamics model, task hooks, metrics) can. With user code the core saves
what a step may change first and puts it back if the step fails, and it checks what
user code returns (:class:`GuardMixin`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.hooks import CompositeHooks, StepView

__all__ = ["NonFiniteStateError", "GuardMixin", "builtin_hooks"]


class NonFiniteStateError(FloatingPointError):
    """A step made the state NaN or inf; the message names the source."""


def builtin_hooks(hooks: Any) -> bool:
    """Whether every part of a task's hooks is this package's own code."""
    if hooks is None:
        return True
    parts = hooks.parts if isinstance(hooks, CompositeHooks) else [hooks]
    return all(type(p).__module__.startswith("formation_env.") for p in parts)


class GuardMixin:
    """Save, restore and the checks of user code, for :class:`~formation_env.core.FormationCore`."""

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
