"""The compiled task kernel: metrics, rewards, episode accumulators, observations.

After a dynamics model has moved the robots (``formation_env.dynamics``), one pass
per environment computes, from the true poses, every per-step metric of
docs/environment.md, "Metrics" (front points, pairwise distances, formation errors,
collisions), the rewards and terminations, the episode accumulators, and writes the
observation from the measured (optionally noisy) poses. The loop over environments
is ``prange`` in :func:`task_parallel` (on more than one thread) and a plain loop in
:func:`task_serial` (compiled without reference counting, see ``SERIAL``); both run
the same per-environment code (:func:`_task_env`), so one environment of a batch and
a lone environment compute the same numbers, bit for bit.

Array layouts (``B`` environments, ``n`` robots, ``m = n - 1`` others per robot, in
the cyclic order ``j = (i + k + 1) % n`` of the observation). State is packed into
few arrays because every array argument costs the dispatcher time on each call
(about 0.2 us), which is most of a step of one small team:

* ``rs`` ``(B, n, R_SIZE)`` per-robot state shared with the dynamics kernels
  (columns ``R_*`` of ``formation_env.dynamics._common``);
* ``geom`` ``(n, n, 3)``: slots ``k < m``: ``c_ij`` [m] and the graph mask (1/0);
  slot ``m``: robot ``i``'s goal slot ``g_i`` [m] in the world and 1 when the task
  anchors the formation there (a static neighbour, the single robot's "static goal"
  of the paper's Sec. 1), else 0;
* ``obst`` ``(K, 3)``: static obstacle discs ``[x, y, radius]`` [m]; ``K = 0`` for
  none (the obstacle loops then never run);
* ``tp`` the float64 task parameters (indices ``T_*`` below);
* ``acc`` ``(B, A_SIZE)`` episode accumulators (indices ``A_*``), ``ring`` ``(B, W,
  2)`` the tail's front-point speed and formation error;
* ``env_out`` ``(B, M_SIZE)`` per-environment metrics and ``[terminated,
  truncated]`` and the obstacle metrics (indices ``M_*``); ``agent_out`` ``(B, n,
  4)`` per-robot error, nearest distance, collision (with another robot or an
  obstacle) and depth inside ``d`` (the distance penalty).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from formation_env._columns import Columns
from formation_env.dynamics._common import (
    R_ALPHA,
    R_ALPHA_PREV,
    R_COS,
    R_ERR_PREV,
    R_MEAS,
    R_SIN,
    R_U,
    R_U_PREV,
    R_UNSAFE,
)

__all__ = ["task_serial", "task_parallel", "task_params", "first_nonfinite"]

# Task parameters (the float64 vector ``tp``), written by :func:`task_params`.
_t = Columns()
T_D = _t()  # d [m], the least allowed distance between front points
T_TOL = _t()  # the formation tolerance [m] (a fraction of d)
T_COLLIDE = _t()  # 2 r_body [m]: bodies closer than this touch
T_ELL = _t()  # ell [m], the front point's distance ahead of the axle
T_W_PROGRESS = _t()  # reward weights [1/m, -, -, -, -]
T_W_DISTANCE = _t()
T_W_COLLISION = _t()
T_W_CONTROL = _t()
T_W_FORMATION = _t()
T_TERM_COLLISION = _t()  # 1: a collision ends the episode
T_TERM_SUCCESS = _t()  # 1: reaching the formation ends the episode
T_MAX_CYCLES = _t()  # steps of an episode
T_DT = _t()  # the sample period [s]
T_VIOLATION = _t()  # the violation distance [m] (0.98 d)
T_POINT = _t()  # 1 for point robots (ell = 0: no heading)
T_POS_NOISE = _t()  # measurement noise of positions [m] and headings [rad]
T_HEAD_NOISE = _t()
T_SLOT_HEADING = _t()  # observation slots of the fields the kernel writes (-1: none)
T_SLOT_ERROR = _t()
T_SLOT_RELATIVE = _t()
T_SLOT_HEADINGS = _t()
T_SIZE = _t.size

# Episode accumulators (``acc`` ``(B, A_SIZE)``), read by ``formation_env.episode``.
_a = Columns()
A_MIN_RATIO = _a()  # least min_distance / d so far
A_COLLISION = _a()  # 1 once any body touched
A_VIOLATION = _a()  # 1 once front points came closer than 0.98 d
A_EFFORT = _a()  # sum of dt mean_i ||u_i||^2 [m^2/s]
A_PATH = _a()  # sum of the mean front-point step length [m]
A_TV = _a()  # sum of mean_i ||u_i(t) - u_i(t-1)|| [m/s]
A_RETURN = _a()  # sum of the team's mean reward
A_LAST_BAD = _a()  # the last step with the formation error above tolerance (-1: none)
A_OBSTACLE_COLLISION = _a()  # 1 once a body touched an obstacle disc
A_OBSTACLE_CLEARANCE = _a()  # least obstacle clearance / d so far
A_SIZE = _a.size

# Per-environment step metrics (``env_out`` ``(B, M_SIZE)``): the public keys are
# declared in ``formation_env.schema``. M_TERMINATED and M_TRUNCATED stay adjacent
# (the core reads them as one slice).
_m = Columns()
M_ERROR = _m()  # formation error [m]
M_MIN_DISTANCE = _m()  # least front-point distance [m]
M_RATIO = _m()  # M_MIN_DISTANCE / d
M_COLLISION = _m()  # 1: two bodies (or a body and a disc) overlap
M_VIOLATION = _m()  # 1: front points closer than 0.98 d
M_REACHED = _m()  # 1: formation error within tolerance
M_TERMINATED = _m()
M_TRUNCATED = _m()
M_OBSTACLE_COLLISION = _m()  # 1: a body touches an obstacle disc
# Min over robots and obstacles of (front-point distance to the disc's edge) / d,
# +inf without obstacles (the infimum of an empty set).
M_OBSTACLE_CLEARANCE = _m()
M_SIZE = _m.size


def task_params(
    task, config, violation_ratio: float, tolerance: float, layout
) -> np.ndarray:
    """The float64 parameter vector of the task kernel (units of the config)."""
    tp = np.zeros(T_SIZE)
    sl = layout.slices
    # A field the layout leaves out (the others, with a k-nearest observation) has
    # slot -1 and is not written.
    tp[T_SLOT_HEADING] = sl["heading"].start
    tp[T_SLOT_ERROR] = sl["formation_error"].start
    tp[T_SLOT_RELATIVE] = (
        sl["relative_positions"].start if "relative_positions" in sl else -1
    )
    tp[T_SLOT_HEADINGS] = (
        sl["relative_headings"].start if "relative_headings" in sl else -1
    )
    tp[T_D] = task.d
    tp[T_TOL] = tolerance * task.d
    tp[T_COLLIDE] = 2.0 * task.body_radius
    tp[T_ELL] = task.ell
    tp[T_W_PROGRESS] = config.reward_progress / task.d
    tp[T_W_DISTANCE] = config.reward_distance
    tp[T_W_COLLISION] = config.reward_collision
    tp[T_W_CONTROL] = config.reward_control
    tp[T_W_FORMATION] = config.reward_formation
    tp[T_TERM_COLLISION] = float(config.terminate_on_collision)
    tp[T_TERM_SUCCESS] = float(config.terminate_on_success)
    tp[T_MAX_CYCLES] = task.max_cycles
    tp[T_DT] = task.dt
    tp[T_VIOLATION] = violation_ratio * task.d
    tp[T_POINT] = float(task.ell == 0.0)
    tp[T_POS_NOISE] = config.position_noise
    tp[T_HEAD_NOISE] = config.heading_noise
    return tp


INLINE = dict(cache=True, inline="always", error_model="numpy")


@njit(**INLINE)
def _pairs(b, rs, poses, geom, tp, agent_out):
    """Front points; per-robot error, nearest distance, collision, depth inside d."""
    n = rs.shape[1]
    ell, d, collide = tp[T_ELL], tp[T_D], tp[T_COLLIDE]
    for i in range(n):
        rs[b, i, R_ALPHA] = poses[b, i, 0] + ell * rs[b, i, R_COS]
        rs[b, i, R_ALPHA + 1] = poses[b, i, 1] + ell * rs[b, i, R_SIN]
    reach2 = (collide + 2.0 * ell) ** 2
    d2 = d * d
    for i in range(n):
        err2_max, dist2_min, deep, hit = 0.0, np.inf, 0.0, 0.0
        xi, yi = rs[b, i, R_ALPHA], rs[b, i, R_ALPHA + 1]
        j = i
        for k in range(n - 1):
            j += 1  # the others in cyclic order (i + k + 1) % n, without a modulo
            if j == n:
                j = 0
            rx, ry = rs[b, j, R_ALPHA] - xi, rs[b, j, R_ALPHA + 1] - yi
            dist2 = rx * rx + ry * ry
            dist2_min = min(dist2_min, dist2)
            if geom[i, k, 2] != 0.0:
                ex, ey = rx - geom[i, k, 0], ry - geom[i, k, 1]
                err2_max = max(err2_max, ex * ex + ey * ey)
            if dist2 < d2:
                deep += max(0.0, 1.0 - math.sqrt(dist2) * (1.0 / d))
            # Bodies can only touch when front points are within 2 (r_body + ell).
            if dist2 < reach2:
                cx = poses[b, j, 0] - poses[b, i, 0]
                cy = poses[b, j, 1] - poses[b, i, 1]
                if cx * cx + cy * cy < collide * collide:
                    hit = 1.0
        if geom[i, n - 1, 2] != 0.0:  # the goal slot: an edge to a static node
            ex, ey = xi - geom[i, n - 1, 0], yi - geom[i, n - 1, 1]
            err2_max = max(err2_max, ex * ex + ey * ey)
        agent_out[b, i, 0] = math.sqrt(err2_max)
        agent_out[b, i, 1] = math.sqrt(dist2_min)
        agent_out[b, i, 2] = hit
        agent_out[b, i, 3] = deep


@njit(**INLINE)
def _obstacles(b, rs, poses, obst, tp, agent_out, env_out):
    """Body contact with the obstacle discs (a collision too) and their clearance."""
    hit, clearance = 0.0, np.inf
    body = 0.5 * tp[T_COLLIDE]
    for i in range(rs.shape[1]):
        ax, ay = rs[b, i, R_ALPHA], rs[b, i, R_ALPHA + 1]
        px, py = poses[b, i, 0], poses[b, i, 1]
        for k in range(obst.shape[0]):
            ox, oy, radius = obst[k, 0], obst[k, 1], obst[k, 2]
            fx, fy = ax - ox, ay - oy
            clearance = min(clearance, math.sqrt(fx * fx + fy * fy) - radius)
            cx, cy = px - ox, py - oy
            reach = radius + body
            if cx * cx + cy * cy < reach * reach:
                agent_out[b, i, 2] = 1.0
                hit = 1.0
    env_out[b, M_OBSTACLE_COLLISION] = hit
    env_out[b, M_OBSTACLE_CLEARANCE] = clearance * (1.0 / tp[T_D])


@njit(**INLINE)
def _team(b, agent_out, tp, env_out):
    """Team metrics of the instant from the per-robot ones."""
    error, nearest, hit = 0.0, np.inf, 0.0
    for i in range(agent_out.shape[1]):
        error = max(error, agent_out[b, i, 0])
        nearest = min(nearest, agent_out[b, i, 1])
        hit = max(hit, agent_out[b, i, 2])
    env_out[b, M_ERROR] = error
    env_out[b, M_MIN_DISTANCE] = nearest
    env_out[b, M_RATIO] = nearest * (1.0 / tp[T_D])
    env_out[b, M_COLLISION] = hit
    env_out[b, M_VIOLATION] = 1.0 if nearest < tp[T_VIOLATION] else 0.0
    env_out[b, M_REACHED] = 1.0 if error <= tp[T_TOL] else 0.0
    env_out[b, M_TERMINATED] = 0.0
    env_out[b, M_TRUNCATED] = 0.0


@njit(**INLINE)
def _measure(b, rs, poses, noise, tp):
    """Measured front points and headings ``[x, y, cos, sin]`` (noisy or true)."""
    ell, point = tp[T_ELL], tp[T_POINT] != 0.0
    noisy = noise.shape[0] > 0
    for i in range(rs.shape[1]):
        c, s = rs[b, i, R_COS], rs[b, i, R_SIN]
        if noisy:
            if not point:
                theta = poses[b, i, 2] + tp[T_HEAD_NOISE] * noise[b, i, 2]
                c, s = np.cos(theta), np.sin(theta)
            x = poses[b, i, 0] + tp[T_POS_NOISE] * noise[b, i, 0] + ell * c
            y = poses[b, i, 1] + tp[T_POS_NOISE] * noise[b, i, 1] + ell * s
        else:
            x, y = rs[b, i, R_ALPHA], rs[b, i, R_ALPHA + 1]
        rs[b, i, R_MEAS], rs[b, i, R_MEAS + 1] = x, y
        rs[b, i, R_MEAS + 2], rs[b, i, R_MEAS + 3] = c, s


@njit(**INLINE)
def _observe(b, rs, poses, noise, geom, tp, template, obs):
    """Write the observation rows of ``b`` from the measured poses.

    No slices or views anywhere in the kernel: an array made inside the loop would
    make numba count references of every array argument at every environment.
    """
    n = rs.shape[1]
    point = tp[T_POINT] != 0.0
    _measure(b, rs, poses, noise, tp)
    head, phi = int(tp[T_SLOT_HEADING]), int(tp[T_SLOT_ERROR])
    rel, relh = int(tp[T_SLOT_RELATIVE]), int(tp[T_SLOT_HEADINGS])
    others = rel >= 0
    for i in range(n):
        for q in range(template.shape[1]):
            obs[b, i, q] = template[i, q]
        xi, yi = rs[b, i, R_MEAS], rs[b, i, R_MEAS + 1]
        ci, si = rs[b, i, R_MEAS + 2], rs[b, i, R_MEAS + 3]
        px, py = 0.0, 0.0
        j = i
        for k in range(n - 1):
            j += 1
            if j == n:
                j = 0
            rx, ry = rs[b, j, R_MEAS] - xi, rs[b, j, R_MEAS + 1] - yi
            if others:
                obs[b, i, rel + 2 * k] = rx
                obs[b, i, rel + 2 * k + 1] = ry
            if geom[i, k, 2] != 0.0:
                px += rx - geom[i, k, 0]
                py += ry - geom[i, k, 1]
            if others and not point:
                # cos and sin of theta_j - theta_i by the addition formulas.
                cj, sj = rs[b, j, R_MEAS + 2], rs[b, j, R_MEAS + 3]
                obs[b, i, relh + 2 * k] = cj * ci + sj * si
                obs[b, i, relh + 2 * k + 1] = sj * ci - cj * si
        if geom[i, n - 1, 2] != 0.0:  # attraction to the goal slot g_i
            px += geom[i, n - 1, 0] - xi
            py += geom[i, n - 1, 1] - yi
        obs[b, i, phi] = px
        obs[b, i, phi + 1] = py
        if not point:
            obs[b, i, head] = ci
            obs[b, i, head + 1] = si


@njit(**INLINE)
def _rewards(b, actions, rs, agent_out, env_out, tp, rewards):
    """Per-robot rewards; returns their mean over robots.

    The terms are those of docs/environment.md, "Actions, dynamics, observations,
    rewards".
    """
    n = rs.shape[1]
    reached = env_out[b, M_REACHED]
    total = 0.0
    for i in range(n):
        ax = min(max(actions[b, i, 0], -1.0), 1.0)
        ay = min(max(actions[b, i, 1], -1.0), 1.0)
        r = tp[T_W_PROGRESS] * (rs[b, i, R_ERR_PREV] - agent_out[b, i, 0])
        r -= tp[T_W_DISTANCE] * agent_out[b, i, 3]
        r -= tp[T_W_COLLISION] * agent_out[b, i, 2]
        r -= tp[T_W_CONTROL] * (ax * ax + ay * ay)
        r += tp[T_W_FORMATION] * reached
        rewards[b, i] = r
        total += r
    return total * (1.0 / n)


@njit(**INLINE)
def _accumulate(b, rs, agent_out, env_out, tp, t, acc, ring, mean_reward):
    """Terminations and the episode accumulators of one step of ``b``."""
    n = rs.shape[1]
    inv_n = 1.0 / n
    step_len, tv, effort = 0.0, 0.0, 0.0
    for i in range(n):
        sx = rs[b, i, R_ALPHA] - rs[b, i, R_ALPHA_PREV]
        sy = rs[b, i, R_ALPHA + 1] - rs[b, i, R_ALPHA_PREV + 1]
        step_len += math.sqrt(sx * sx + sy * sy)
        ux, uy = rs[b, i, R_U], rs[b, i, R_U + 1]
        dx, dy = ux - rs[b, i, R_U_PREV], uy - rs[b, i, R_U_PREV + 1]
        tv += math.sqrt(dx * dx + dy * dy)
        effort += ux * ux
        effort += uy * uy
        rs[b, i, R_ERR_PREV] = agent_out[b, i, 0]
        rs[b, i, R_U_PREV], rs[b, i, R_U_PREV + 1] = ux, uy
        rs[b, i, R_ALPHA_PREV] = rs[b, i, R_ALPHA]
        rs[b, i, R_ALPHA_PREV + 1] = rs[b, i, R_ALPHA + 1]
        rs[b, i, R_UNSAFE] = max(rs[b, i, R_UNSAFE], _unsafe(b, i, agent_out, tp))
    step = t[b] + 1
    t[b] = step
    terminated = (tp[T_TERM_COLLISION] != 0.0 and env_out[b, M_COLLISION] != 0.0) or (
        tp[T_TERM_SUCCESS] != 0.0 and env_out[b, M_REACHED] != 0.0
    )
    env_out[b, M_TERMINATED] = 1.0 if terminated else 0.0
    env_out[b, M_TRUNCATED] = (
        1.0 if (not terminated and step >= tp[T_MAX_CYCLES]) else 0.0
    )
    mean_step = step_len * inv_n
    acc[b, A_TV] += 0.0 if step == 1 else tv * inv_n  # no previous command at first
    acc[b, A_EFFORT] += effort * (tp[T_DT] * inv_n)
    acc[b, A_PATH] += mean_step
    acc[b, A_RETURN] += mean_reward
    acc[b, A_MIN_RATIO] = min(acc[b, A_MIN_RATIO], env_out[b, M_RATIO])
    acc[b, A_COLLISION] = max(acc[b, A_COLLISION], env_out[b, M_COLLISION])
    acc[b, A_VIOLATION] = max(acc[b, A_VIOLATION], env_out[b, M_VIOLATION])
    acc[b, A_OBSTACLE_COLLISION] = max(
        acc[b, A_OBSTACLE_COLLISION], env_out[b, M_OBSTACLE_COLLISION]
    )
    acc[b, A_OBSTACLE_CLEARANCE] = min(
        acc[b, A_OBSTACLE_CLEARANCE], env_out[b, M_OBSTACLE_CLEARANCE]
    )
    if env_out[b, M_ERROR] > tp[T_TOL]:
        acc[b, A_LAST_BAD] = step
    # Only the tail matters for trapped and livelock: a ring buffer.
    slot = (step - 1) % ring.shape[1]
    ring[b, slot, 0] = mean_step * (1.0 / tp[T_DT])
    ring[b, slot, 1] = env_out[b, M_ERROR]


@njit(**INLINE)
def _start(b, rs, agent_out, env_out, tp, t, acc, ring):
    """Initialise the accumulators of a new episode in ``b``."""
    t[b] = 0
    for q in range(acc.shape[1]):
        acc[b, q] = 0.0
    acc[b, A_MIN_RATIO] = env_out[b, M_RATIO]
    acc[b, A_COLLISION] = env_out[b, M_COLLISION]
    acc[b, A_VIOLATION] = env_out[b, M_VIOLATION]
    acc[b, A_OBSTACLE_COLLISION] = env_out[b, M_OBSTACLE_COLLISION]
    acc[b, A_OBSTACLE_CLEARANCE] = env_out[b, M_OBSTACLE_CLEARANCE]
    acc[b, A_LAST_BAD] = 0.0 if env_out[b, M_ERROR] > tp[T_TOL] else -1.0
    for q in range(ring.shape[1]):
        ring[b, q, 0], ring[b, q, 1] = 0.0, 0.0
    for i in range(rs.shape[1]):
        rs[b, i, R_ERR_PREV] = agent_out[b, i, 0]
        rs[b, i, R_ALPHA_PREV] = rs[b, i, R_ALPHA]
        rs[b, i, R_ALPHA_PREV + 1] = rs[b, i, R_ALPHA + 1]
        rs[b, i, R_U_PREV], rs[b, i, R_U_PREV + 1] = 0.0, 0.0
        rs[b, i, R_UNSAFE] = _unsafe(b, i, agent_out, tp)


@njit(**INLINE)
def _unsafe(b, i, agent_out, tp):
    """1 when robot ``i`` is unsafe at this instant, else 0.

    Unsafe: another front point closer than the violation distance (0.98 d, as
    ``violation``), or its body touching a robot or an obstacle (GCBF+'s "unsafe",
    per robot).
    """
    if agent_out[b, i, 1] < tp[T_VIOLATION] or agent_out[b, i, 2] != 0.0:
        return 1.0
    return 0.0


@njit(**INLINE)
def _task_env(
    b, start, actions, poses, rs, noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out
):  # fmt: skip
    _pairs(b, rs, poses, geom, tp, agent_out)
    _obstacles(b, rs, poses, obst, tp, agent_out, env_out)
    _team(b, agent_out, tp, env_out)
    if start:
        _start(b, rs, agent_out, env_out, tp, t, acc, ring)
    else:
        mean_reward = _rewards(b, actions, rs, agent_out, env_out, tp, rewards)
        _accumulate(b, rs, agent_out, env_out, tp, t, acc, ring, mean_reward)
    _observe(b, rs, poses, noise, geom, tp, template, obs)


# The serial kernels run without numba's reference counting (``_nrt=False``; they
# allocate nothing): with it, every inlined helper's array arguments were counted
# in and out at each environment, which made the plain loop about 3x slower than
# the same body under ``prange`` (whose outlined body is not counted). Measured
# (best of 40, one thread): 31 -> 10 us at 64 x 3, 0.46 -> 0.14 ms at 1024 x 3,
# 3.8 -> 1.2 ms at 8192 x 3; the same bits.
SERIAL = dict(cache=True, error_model="numpy", _nrt=False)


@njit(**SERIAL)
def task_serial(
    active, start, actions, poses, rs, noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out
):  # fmt: skip
    """Evaluate every environment ``b`` with ``active[b]`` (one thread).

    ``start`` true begins new episodes (accumulators initialised, no reward);
    otherwise the step after the dynamics: rewards, terminations, accumulators.
    Always writes the metrics and ``obs``.
    """
    for b in range(poses.shape[0]):
        if active[b]:
            _task_env(b, start, actions, poses, rs, noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out)  # fmt: skip


# The prange kernels run without reference counting too (the same bits): with it, two
# threads were slower than one serial thread at 8192 x 3 (zero actions: 0.67x -> 1.62x).
@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def _task_prange(
    active, start, actions, poses, rs, noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out
):  # fmt: skip
    for b in prange(poses.shape[0]):
        if active[b]:
            _task_env(b, start, actions, poses, rs, noise, geom, obst, tp, template, t, acc, ring, obs, rewards, env_out, agent_out)  # fmt: skip


def task_parallel(*args) -> None:
    """:func:`task_serial` with the environments spread over numba's threads.

    Takes :func:`task_serial`'s arguments. With one thread (``numba.set_num_threads(1)``
    in the calling thread) it runs :func:`task_serial` in the caller instead: as
    fast as the ``prange`` body, without handing the work to a pool thread and
    waiting for it, which under load can cost more than the kernel (the pool thread
    must first get a core). Decided here rather than in the kernel: reading numba's
    thread count inside compiled code would keep it out of the on-disk cache.
    """
    if numba.get_num_threads() == 1:
        task_serial(*args)
    else:
        _task_prange(*args)


@njit(cache=True, inline="always", error_model="numpy")
def nonfinite_robot(b, poses, extra, rs):
    """The first robot ``i`` of environment ``b`` whose state is not finite, or ``-1``.

    Reads its pose, extra state and heading ``cos``/``sin`` (what the next step and
    the metrics read).
    """
    for i in range(poses.shape[1]):
        total = poses[b, i, 0] + poses[b, i, 1] + poses[b, i, 2]
        total += rs[b, i, R_COS] + rs[b, i, R_SIN]
        for k in range(extra.shape[2]):
            total += extra[b, i, k]
        # NaN and inf (of either sign) propagate into the sum; finite values
        # bounded as the state is cannot overflow it.
        if not math.isfinite(total):
            return i
    return -1


@njit(**SERIAL)
def first_nonfinite(active, poses, extra, rs):
    """The first robot whose state is not finite after a dynamics step, or ``-1``.

    Checks each active environment (:func:`nonfinite_robot`) and returns ``b * n + i``
    of the first robot with a NaN or inf. One pass over the state: a small share of
    a step.
    """
    for b in range(poses.shape[0]):
        if active[b]:
            i = nonfinite_robot(b, poses, extra, rs)
            if i >= 0:
                return b * poses.shape[1] + i
    return -1
