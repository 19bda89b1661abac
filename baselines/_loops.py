"""The analytic laws' compiled episode loop (``formation_env.fused``'s contract).

:func:`law_loop` runs a law and the env's step together in compiled code, many steps
per call: each step it decodes every running robot's observation (the fields the
controllers read through the layout), evaluates the same row kernel that
``act_batch`` runs (:mod:`baselines._kernels`), converts the front-point velocity
into float32 actions as :func:`formation_env.kinematics.front_point_velocity_to_action`
does, and steps the env with :func:`formation_env.fused.env_step`. The actions are
those of ``act_batch`` to the last bit: the same kernels on the same float64 inputs,
the same operations in the same order for the conversion
(``tests/baselines/test_loops.py``).

One loop serves every law (``kind``), so that numba compiles it once per process
(a loop that took the law as a function argument could not be cached on disk).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from baselines._kernels import VARIANTS, _cbf, _khatib, _vector_field
from formation_env.fused import (
    CONTINUE,
    E_ACTIONS,
    E_ACTIVE,
    E_OBS,
    LAW_FALLBACK,
    env_step,
)

__all__ = ["law_loop", "law_tuple", "VECTOR_FIELD", "KHATIB", "CBF"]

VECTOR_FIELD, KHATIB, CBF = 0, 1, 2
"""The laws of :func:`law_loop` (``law[0]``)."""

_FIELDS = (
    "formation_error",
    "relative_positions",
    "desired_relative_positions",
    "heading",
    "obstacles",
    "obstacle_mask",
    "neighbour_mask",
)
"""The observation fields a law reads, in the order of ``law[1]`` (-1: absent)."""


@njit(cache=True, error_model="numpy")
def _gather(
    obs, b, cols, fe, rel, desired, discs, disc_mask, graph
):  # pragma: no cover
    """Environment ``b``'s decoded fields, float64, as ``LawController.field``."""
    for i in range(fe.shape[0]):
        o = obs[b, i]
        fe[i, 0], fe[i, 1] = o[cols[0]], o[cols[0] + 1]
        for j in range(rel.shape[1]):
            for c in range(2):
                rel[i, j, c] = o[cols[1] + 2 * j + c]
                desired[i, j, c] = o[cols[2] + 2 * j + c]
        for k in range(discs.shape[1]):
            for c in range(3):
                discs[i, k, c] = o[cols[4] + 3 * k + c]
            disc_mask[i, k] = o[cols[5] + k]
        for j in range(graph.shape[1]):
            graph[i, j] = o[cols[6] + j]


@njit(cache=True, error_model="numpy")
def _to_actions(obs, b, head, conv, u, actions):  # pragma: no cover - compiled
    """``front_point_velocity_to_action`` of environment ``b``; false if not finite."""
    mode, u_max, ell, v_max, omega_max = conv
    for i in range(u.shape[0]):
        ux, uy = u[i, 0], u[i, 1]
        if mode == 0:
            a0, a1 = np.float32(ux / u_max), np.float32(uy / u_max)
        else:
            c, s = np.float64(obs[b, i, head]), np.float64(obs[b, i, head + 1])
            v = c * ux + s * uy
            omega = (c * uy - s * ux) / ell
            a0, a1 = np.float32(v / v_max), np.float32(omega / omega_max)
        if not (np.isfinite(a0) and np.isfinite(a1)):
            return False
        actions[b, i, 0], actions[b, i, 1] = a0, a1
    return True


@njit(cache=True, error_model="numpy")
def _velocity(law, obs, b):  # pragma: no cover - compiled
    """The law's front-point velocities of environment ``b`` into ``law[13]``.

    Returns false where a row needs the full QP (the CBF filter's rare case, run in
    Python by ``act_batch``).
    """
    kind, cols, fe, rel, desired, discs, disc_mask, graph, u = (
        law[0], law[1], law[7], law[8], law[9], law[10], law[11], law[12], law[13]
    )  # fmt: skip
    _gather(obs, b, cols, fe, rel, desired, discs, disc_mask, graph)
    if kind == VECTOR_FIELD:
        _vector_field(fe, rel, desired, discs, disc_mask, graph, law[3], u)
    elif kind == KHATIB:
        _khatib(fe, rel, desired, discs, disc_mask, law[4], law[5], u)
    else:
        how = law[14]
        _cbf(fe, rel, desired, discs, disc_mask, law[6], u, how, law[15], law[16])
        for r in range(how.shape[0]):
            if how[r] == 3:
                return False
    return True


@njit(cache=True, error_model="numpy")
def law_loop(max_steps, law, env):  # pragma: no cover - compiled
    """Up to ``max_steps`` steps of the law and the env (``formation_env.fused``).

    Returns:
        ``(steps, code, bad)`` as :func:`formation_env.fused.env_step` reports them;
        ``LAW_FALLBACK`` before a step whose actions Python must make.
    """
    active, actions, obs = env[E_ACTIVE], env[E_ACTIONS], env[E_OBS]
    head, conv = law[1][3], law[2]
    for s in range(max_steps):
        for b in range(active.shape[0]):
            if active[b]:
                if not _velocity(law, obs, b):
                    return s, LAW_FALLBACK, -1
                if not _to_actions(obs, b, head, conv, law[13], actions):
                    return s, LAW_FALLBACK, -1
        code, bad = env_step(env)
        if code != CONTINUE:
            return s + 1, code, bad
    return max_steps, CONTINUE, -1


def law_tuple(
    kind: int,
    task: Any,
    vector_field: tuple = (0.0,) * 9,
    khatib: tuple = (0.0,) * 7,
    variant: str = "gradient",
    cbf: tuple = (0.0,) * 6,
    degree_normalised: bool = False,
) -> tuple:
    """The ``law`` argument of :func:`law_loop` for one env's task.

    Args:
        kind: ``VECTOR_FIELD``, ``KHATIB`` or ``CBF``.
        task: the env's ``TaskInfo`` (layout, team size, action scaling).
        vector_field: the gains of ``_vector_field`` (``vector_field_gains``).
        khatib: the gains of ``_khatib``.
        variant: Khatib's form (``"gradient"`` or ``"printed"``).
        cbf: the gains of ``_cbf``.
        degree_normalised: the vector field divides ``k`` by the degree.
    """
    sl, n = task.layout.slices, task.n_agents
    cols = np.array([sl[f].start if f in sl else -1 for f in _FIELDS], np.int64)
    m = (sl["relative_positions"].stop - sl["relative_positions"].start) // 2
    discs = (
        (sl["obstacles"].stop - sl["obstacles"].start) // 3 if "obstacles" in sl else 0
    )
    unicycle = task.action_type != "front_point" and task.dynamics != "point"
    conv = (
        int(unicycle), float(task.u_max), float(task.ell if unicycle else 1.0),
        float(task.v_max if unicycle else 1.0), float(task.omega_max if unicycle else 1.0),
    )  # fmt: skip
    total = m + discs
    return (
        int(kind), cols, conv,
        tuple(float(g) for g in vector_field), tuple(float(g) for g in khatib),
        int(VARIANTS[variant]), tuple(float(g) for g in cbf),
        np.zeros((n, 2)), np.zeros((n, m, 2)), np.zeros((n, m, 2)),
        np.zeros((n, discs, 3)), np.zeros((n, discs)),
        np.zeros((n, m if degree_normalised else 0)), np.zeros((n, 2)),
        np.zeros(n, np.int64), np.zeros((n, total, 2)), np.zeros((n, total)),
    )  # fmt: skip
