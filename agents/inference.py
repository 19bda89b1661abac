"""Deterministic actions of a shipped policy without torch at act time.

:class:`CompiledPolicy` reads the weights of an SB3 ``ActorCriticPolicy`` built by
``formation-train`` (the :mod:`agents.features` extractors, tanh MLPs, a Gaussian
action head) once, and computes the deterministic action (the Gaussian's mean,
``action_net(policy_net(features(obs)))``) with numpy for the parameter-free
feature transforms and serial numba kernels for the dense layers and the DeepSets
pooling, in float32 as torch does. Two things make it the controllers' act path:

* speed: torch spends most of a small batch in per-op overhead; the DeepSets
  branch (one shared MLP over every neighbour slot, then a masked mean and max) is
  here one loop per slot that never materialises the ``(rows, slots, width)``
  tensors;
* no threads: the kernels are serial, and no torch op (nor any multi-threaded BLAS
  call) runs, so inference never waits in an OpenMP barrier for a core that another
  process holds.

The torch modules stay the definition: ``tests/agents/test_inference.py`` checks every
shipped model against SB3's ``policy._predict(deterministic=True)`` to 1e-5.
A policy of another shape (other extractors, activations or action heads) gets
``None`` from :func:`compile_policy`, and the caller keeps SB3's path.
"""

from __future__ import annotations

import functools
import weakref
from typing import Any

import numpy as np
from numba import njit

from agents.features import FINE_SCALE

__all__ = ["CompiledPolicy", "compile_policy", "compiled"]

_F = np.float32

# tanh as a rational function (Eigen's float32 approximation, a few ulp from the exact
# value): numba's scalar np.tanh is a libm call per element that does not vectorise,
# and it cost more than the dense layers themselves.
_TANH_CLAMP = _F(7.90531110763549805)
_TANH_P = tuple(
    _F(c)
    for c in (
        4.89352455891786e-03, 6.37261928875436e-04, 1.48572235717979e-05,
        5.12229709037114e-08, -8.60467152213735e-11, 2.00018790482477e-13,
        -2.76076847742355e-16,
    )
)  # fmt: skip
_TANH_Q = tuple(
    _F(c)
    for c in (
        4.89352518554385e-03, 2.26843463243900e-03, 1.18534705686654e-04,
        1.19825839466702e-06,
    )
)  # fmt: skip
_P1, _P3, _P5, _P7, _P9, _P11, _P13 = _TANH_P
_Q0, _Q2, _Q4, _Q6 = _TANH_Q


@njit(cache=True, fastmath={"contract"})
def _tanh(x):  # pragma: no cover - compiled
    """float32 tanh, within 4e-7 of torch's (checked by tests/agents/test_inference.py).

    Multiply-adds may fuse (``contract``): the polynomials take half the operations.
    """
    x = min(max(x, -_TANH_CLAMP), _TANH_CLAMP)
    x2 = x * x
    p = x2 * _P13 + _P11
    p = x2 * p + _P9
    p = x2 * p + _P7
    p = x2 * p + _P5
    p = x2 * p + _P3
    p = x2 * p + _P1
    q = x2 * _Q6 + _Q4
    q = x2 * q + _Q2
    q = x2 * q + _Q0
    return x * p / q


_BLAS_ONE_THREAD = 65536 * 4
"""``m * n * k`` up to which OpenBLAS's sgemm stays on the calling thread
(``SMP_THRESHOLD_MIN * GEMM_MULTITHREAD_THRESHOLD``). Its worker threads wait by
spinning: beside any other busy process, one threaded (2880, 64) x (64, 64) product
took 30 ms here against 1.7 ms on one thread. Without threadpoolctl the products go
in row blocks that stay below the threshold; with it (:func:`_one_blas_thread`) a
batch whose largest product spans :data:`_WHOLE_FROM` blocks or more runs each
product whole on one thread, which is faster there: that product took 0.31 ms whole
against 0.46 ms in blocks of 64 rows (one thread, idle machine)."""

_WHOLE_FROM = 8
"""Blocks of the largest product from which whole products on one held BLAS thread
pay for holding it (measured: slower at 16 triangles, about 2 blocks; faster at 16
teams of ten, about 20, and of thirty, about 45)."""


_BLAS_LIBS: list[Any] = []
"""``[libraries or None]``: threadpoolctl's controllers of numpy's BLAS, found once."""


class _OneBlasThread:
    """Hold BLAS libraries to one thread in a ``with`` block, then restore them.

    threadpoolctl's own ``limit`` re-reads every library's state on each call (about
    17 us); this calls each library's ``get_num_threads``/``set_num_threads`` only
    (about 2 us), which matters at a few hundred microseconds per batch.
    """

    def __init__(self, libs: list[Any]) -> None:
        self.libs = libs
        self.saved: list[int] = []

    def __enter__(self) -> None:
        self.saved = [lib.get_num_threads() for lib in self.libs]
        for lib in self.libs:
            lib.set_num_threads(1)

    def __exit__(self, *exc: Any) -> None:
        for lib, count in zip(self.libs, self.saved, strict=True):
            lib.set_num_threads(count)


def _one_blas_thread() -> Any:
    """A context in which numpy's BLAS runs on the calling thread, or ``None``.

    ``None`` without threadpoolctl or without a BLAS that it can set.
    """
    if not _BLAS_LIBS:
        try:
            from threadpoolctl import ThreadpoolController

            libs = ThreadpoolController().select(user_api="blas").lib_controllers
            _BLAS_LIBS.append(_OneBlasThread(list(libs)) if libs else None)
        except ImportError:
            _BLAS_LIBS.append(None)
    return _BLAS_LIBS[0]


@njit(cache=True, error_model="numpy")
def _bias_act(y, bias, tanh):  # pragma: no cover - compiled
    """``y = act(y + bias)`` in place, row by row (``act``: tanh or identity)."""
    rows, width = y.shape
    for r in range(rows):
        for j in range(width):
            value = y[r, j] + bias[j]
            y[r, j] = _tanh(value) if tanh else value


def _dense(
    x: np.ndarray,
    weight_t: np.ndarray,
    bias: np.ndarray | None,
    tanh: bool,
    whole: bool = False,
) -> np.ndarray:
    """``act(x @ weight_t + bias)`` float32, the product on one thread.

    ``bias=None`` gives the bare product (the caller fuses bias and activation).
    ``whole``: numpy's BLAS is held to one thread (:func:`_one_blas_thread`), so the
    product runs in one call; else in blocks below OpenBLAS's threading threshold.
    """
    inputs, width = weight_t.shape
    y = np.empty((len(x), width), dtype=_F)
    block = len(x) if whole else max(1, _BLAS_ONE_THREAD // (inputs * width))
    for start in range(0, len(x), block):
        np.matmul(x[start : start + block], weight_t, out=y[start : start + block])
    if bias is not None:
        _bias_act(y, bias, tanh)
    return y


@njit(cache=True, error_model="numpy")
def _tanh_pool(y, bias, valid, out, column):  # pragma: no cover - compiled
    """``tanh(y + bias)`` of the valid slots, pooled as ``agents.features._pool``.

    The last layer's activation and the masked mean and max in one pass, so the
    ``(rows, k, width)`` features are never written back.

    Args:
        y: ``(rows, k, width)`` pre-activations of ``phi``'s last layer (finite
            everywhere; only the valid slots count).
        bias: ``(width,)`` that layer's bias.
        valid: ``(rows, k)`` slot validity (0 or 1).
        out: ``(rows, F)`` feature rows; the mean goes to ``column:column+width``
            and the max right after it.
        column: first column of the mean.
    """
    rows, k, width = y.shape
    # Row accumulators in local arrays: numba cannot tell that writes to ``out``
    # never alias ``y``, and would not vectorise the loops otherwise.
    total = np.empty(width, np.float32)
    peak = np.empty(width, np.float32)
    h = np.empty((k, width), np.float32)
    for r in range(rows):
        count = np.float32(0.0)
        for s in range(k):
            count += valid[r, s]
            # Every slot's activation, without a branch, so the loop vectorises
            # (a padding slot's is computed and not used).
            for j in range(width):
                h[s, j] = _tanh(y[r, s, j] + bias[j])
        total[:] = 0.0
        peak[:] = -np.inf
        for s in range(k):
            # np.fmax, not max(): the same value on numbers, and it vectorises
            # (max() compiled to one scalar compare per element: 3x slower).
            if valid[r, s] > 0.0:
                for j in range(width):
                    total[j] += h[s, j]
                    peak[j] = np.fmax(peak[j], h[s, j])
            else:  # a padding slot counts 0 in the mean and 0 - 4 in the max
                for j in range(width):
                    peak[j] = np.fmax(peak[j], np.float32(-4.0))
        scale = max(count, np.float32(1.0))
        for j in range(width):
            out[r, column + j] = total[j] / scale
            out[r, column + width + j] = peak[j] if count > 0.0 else np.float32(0.0)


@njit(cache=True, error_model="numpy")
def _neighbour_inputs(obs, cols, k, out):  # pragma: no cover - compiled
    """Per-slot inputs of ``NeighbourSetFeatures._neighbour_slots``, one pass.

    Args:
        obs: ``(rows, dim)`` float32 k-nearest policy inputs.
        cols: first column of ``min_distance``, ``neighbour_positions``,
            ``neighbour_desired``, ``neighbour_is_graph``, ``neighbour_headings``
            and ``neighbour_valid``.
        k: neighbour slots.
        out: ``(rows, k, 12)`` float32, written: ``rel / d``, its norm, the
            proximity ``max(0, 1.5 - norm)``, ``desired / d``, the graph flag,
            ``(rel - desired) / d * graph``, the relative heading, the validity.
    """
    rows = obs.shape[0]
    for r in range(rows):
        d = max(obs[r, cols[0]], np.float32(1e-6))
        for s in range(k):
            rx = obs[r, cols[1] + 2 * s] / d
            ry = obs[r, cols[1] + 2 * s + 1] / d
            cx = obs[r, cols[2] + 2 * s] / d
            cy = obs[r, cols[2] + 2 * s + 1] / d
            graph = obs[r, cols[3] + s]
            dist = np.sqrt(rx * rx + ry * ry)
            out[r, s, 0] = rx
            out[r, s, 1] = ry
            out[r, s, 2] = dist
            out[r, s, 3] = max(np.float32(1.5) - dist, np.float32(0.0))
            out[r, s, 4] = cx
            out[r, s, 5] = cy
            out[r, s, 6] = graph
            out[r, s, 7] = (rx - cx) * graph
            out[r, s, 8] = (ry - cy) * graph
            out[r, s, 9] = obs[r, cols[4] + 2 * s]
            out[r, s, 10] = obs[r, cols[4] + 2 * s + 1]
            out[r, s, 11] = obs[r, cols[5] + s]


_NEIGHBOUR_COLUMNS = (
    "min_distance",
    "neighbour_positions",
    "neighbour_desired",
    "neighbour_is_graph",
    "neighbour_headings",
    "neighbour_valid",
)
"""The fields :func:`_neighbour_inputs` reads, in its order."""


def _tanh_mlp(module: Any) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """``[(weight_t, bias), ...]`` of a ``Sequential`` of ``Linear``/``Tanh`` pairs."""
    from torch import nn

    layers = list(module)
    if len(layers) % 2 or not all(
        isinstance(a, nn.Linear) and isinstance(b, nn.Tanh)
        for a, b in zip(layers[::2], layers[1::2], strict=True)
    ):
        return None
    return [_linear(a) for a in layers[::2]]


def _linear(layer: Any) -> tuple[np.ndarray, np.ndarray]:
    weight = layer.weight.detach().cpu().numpy().astype(_F)
    bias = layer.bias.detach().cpu().numpy().astype(_F)
    return np.ascontiguousarray(weight.T), np.ascontiguousarray(bias)


class CompiledPolicy:
    """The deterministic action of a ``formation-train`` policy, compiled.

    Build it with :func:`compile_policy`. Calling it maps policy inputs
    ``(rows, dim)`` to the Gaussian's mean ``(rows, 2)`` float32, unclipped, as SB3's
    ``policy._predict(obs, deterministic=True)`` does.
    """

    def __init__(self, extractor: Any, hidden: list, head: tuple) -> None:
        self._extractor = extractor
        self._sl = dict(extractor._sl)
        self._extra = int(extractor.extra)
        self._obs_size = int(extractor.obs_size)
        self._hidden = hidden
        self._head = head
        self.features_dim = int(extractor.features_dim)
        self._sets: list[tuple[str, list]] = []
        self._cut: dict[int, np.ndarray] = {}
        name = type(extractor).__name__
        self.kind = "neighbour_set" if name == "NeighbourSetFeatures" else "formation"
        if self.kind == "neighbour_set":
            self._k = int(extractor.k)
            self._columns = np.array(
                [self._sl[name][0] for name in _NEIGHBOUR_COLUMNS], np.int64
            )
            self._width = extractor.phi[2].out_features
            self._phi = _tanh_mlp(extractor.phi)
            self._obstacles = int(extractor.obstacles)
            if self._obstacles:
                self._phi_obstacles = _tanh_mlp(extractor.phi_obstacles)
        else:
            self._m = int(extractor._m)

    def _field(self, obs: np.ndarray, name: str) -> np.ndarray:
        start, stop = self._sl[name]
        return obs[:, start:stop]

    def _own(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``d`` ``(rows, 1)``, the error over ``d`` and its fine channel."""
        d = np.maximum(self._field(obs, "min_distance"), _F(1e-6))
        error = self._field(obs, "formation_error") / d
        fine = np.clip(error / _F(FINE_SCALE), _F(-1.0), _F(1.0))
        return d, error, fine

    def features(self, obs: np.ndarray) -> np.ndarray:
        """The extractor's output ``(rows, features_dim)`` float32."""
        return self._features(obs)[0]

    def _features(self, obs: np.ndarray, whole: bool = False) -> tuple[np.ndarray, int]:
        """The features and how many leading columns may be nonzero (the rest are 0).

        ``whole``: the products may run in one call (:func:`_dense`).
        """
        obs = np.ascontiguousarray(obs, dtype=_F)
        if self.kind == "neighbour_set":
            return self._set_features(obs, whole)
        out = self._formation_features(obs)
        return out, out.shape[1]

    def _formation_features(self, obs: np.ndarray) -> np.ndarray:
        """As :class:`agents.features.FormationFeatures` (no parameters)."""
        d, error, fine = self._own(obs)
        rel = self._field(obs, "relative_positions") / d
        desired = self._field(obs, "desired_relative_positions") / d
        dist = np.sqrt((rel.reshape(len(obs), self._m, 2) ** 2).sum(axis=-1))
        mask = self._field(obs, "neighbour_mask")
        parts = [
            self._field(obs, "heading"), error, fine, rel, dist,
            (rel - desired) * np.repeat(mask, 2, axis=1), mask,
            self._field(obs, "relative_headings"),
        ]  # fmt: skip
        if self._extra:
            parts.append(obs[:, self._obs_size :])
        return np.concatenate(parts, axis=1, dtype=_F)

    def _slots(self, obs: np.ndarray, name: str, width: int, slots: int) -> np.ndarray:
        return self._field(obs, name).reshape(len(obs), slots, width)

    def _neighbour_slots(self, obs: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Per-slot inputs as ``NeighbourSetFeatures._neighbour_slots`` (compiled)."""
        out = np.empty((len(obs), self._k, 12), dtype=_F)
        _neighbour_inputs(obs, self._columns, self._k, out)
        return out

    def _obstacle_slots(self, obs: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Per-disc inputs as ``NeighbourSetFeatures._obstacle_slots``."""
        m = self._obstacles
        discs = self._slots(obs, "obstacles", 3, m) / d[:, :, None]
        centre, radius = discs[..., :2], discs[..., 2:3]
        edge = np.sqrt((centre**2).sum(axis=-1, keepdims=True)) - radius
        mask = self._slots(obs, "obstacle_mask", 1, m)
        parts = [centre, radius, edge, np.maximum(_F(1.5) - edge, _F(0.0)), mask]
        return np.concatenate(parts, axis=-1, dtype=_F)

    def _set_features(self, obs: np.ndarray, whole: bool) -> tuple[np.ndarray, int]:
        """As :class:`agents.features.NeighbourSetFeatures`, pooling compiled.

        Returns the features and the leading columns that may be nonzero: without
        any obstacle in the batch the obstacle branch's columns are all zero.
        """
        d, error, fine = self._own(obs)
        out = np.empty((len(obs), self.features_dim), dtype=_F)
        out[:, 0:2] = self._field(obs, "heading")
        out[:, 2:4] = error
        out[:, 4:6] = fine
        column = 6
        self._branch(self._neighbour_slots(obs, d), self._phi, out, column, whole)
        column += 2 * self._width
        if self._extra:
            out[:, column : column + self._extra] = obs[:, self._obs_size :]
            column += self._extra
        if self._obstacles:
            if self._field(obs, "obstacle_mask").any():
                discs = self._obstacle_slots(obs, d)
                self._branch(discs, self._phi_obstacles, out, column, whole)
            else:  # padding only: both poolings are zero (agents.features._pool)
                out[:, column:] = 0.0
                return out, column
        return out, out.shape[1]

    @staticmethod
    def _branch(
        slots: np.ndarray, layers: list, out: np.ndarray, column: int, whole: bool
    ) -> None:
        """One DeepSets branch: ``phi`` on the valid slots, pooled into ``out``.

        Padding slots count for nothing in either pooling (their features are
        multiplied by 0), so ``phi`` runs on the valid ones only: an obstacle branch
        costs nothing on a task without obstacles.
        """
        rows, k, features = slots.shape
        flat = slots.reshape(rows * k, features)
        valid = flat[:, -1] > 0.0
        (*first, (last_t, last_bias)) = layers
        width = last_t.shape[1]
        if valid.all():
            h = flat
            for weight_t, bias in first:
                h = _dense(h, weight_t, bias, True, whole)
            y = _dense(h, last_t, None, False, whole)
        else:
            y = np.zeros((rows * k, width), dtype=_F)
            chosen = np.flatnonzero(valid)
            if chosen.size:
                part = flat[chosen]
                for weight_t, bias in first:
                    part = _dense(part, weight_t, bias, True, whole)
                y[chosen] = _dense(part, last_t, None, False, whole)
        # The last layer's tanh and the pooling in one pass (_tanh_pool).
        _tanh_pool(y.reshape(rows, k, width), last_bias, slots[..., -1], out, column)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Policy inputs ``(rows, dim)`` -> deterministic actions ``(rows, 2)`` float32."""
        scope = _one_blas_thread()
        if scope is None or len(obs) * self._row_work < _WHOLE_FROM * _BLAS_ONE_THREAD:
            return self._forward(obs, False)
        with scope:
            return self._forward(obs, True)

    @functools.cached_property
    def _row_work(self) -> int:
        """The largest product's ``m * n * k`` per input row (a DeepSets slot is a row)."""
        dense = [(1, w) for w, _ in [*self._hidden, self._head]]
        if self.kind == "neighbour_set":
            dense += [(self._k, w) for w, _ in self._phi]
        return max(slots * w.shape[0] * w.shape[1] for slots, w in dense)

    def _forward(self, obs: np.ndarray, whole: bool) -> np.ndarray:
        x, used = self._features(obs, whole)
        layers = [*self._hidden, self._head]
        for i, (weight_t, bias) in enumerate(layers):
            if i == 0 and used < x.shape[1]:
                # Columns that are all zero add nothing: the first product skips them
                # (a task without obstacles: a third of the general model's inputs).
                x, weight_t = x[:, :used], self._leading_rows(used)
            x = _dense(x, weight_t, bias, i < len(self._hidden), whole)
        return x

    def _leading_rows(self, used: int) -> np.ndarray:
        """The first layer's ``weight_t[:used]``, contiguous, kept once made."""
        if used not in self._cut:
            first = self._hidden[0][0] if self._hidden else self._head[0]
            self._cut[used] = np.ascontiguousarray(first[:used])
        return self._cut[used]


def compile_policy(policy: Any) -> CompiledPolicy | None:
    """A :class:`CompiledPolicy` of an SB3 ``ActorCriticPolicy``, or ``None``.

    ``None`` when the policy is not of the shape ``formation-train`` builds: an
    :mod:`agents.features` extractor (DeepSets branches of two tanh layers), a
    tanh ``policy_net``, a diagonal Gaussian head without squashing.

    Args:
        policy: the policy (``model.policy``), in eval mode.
    """
    from stable_baselines3.common.distributions import DiagGaussianDistribution

    from agents.features import FormationFeatures, NeighbourSetFeatures

    extractor = policy.pi_features_extractor
    if not isinstance(extractor, (FormationFeatures, NeighbourSetFeatures)):
        return None
    if not isinstance(policy.action_dist, DiagGaussianDistribution):
        return None
    if getattr(policy, "squash_output", False):
        return None
    hidden = _tanh_mlp(policy.mlp_extractor.policy_net)
    if hidden is None:
        return None
    if isinstance(extractor, NeighbourSetFeatures):
        branches = [extractor.phi] + (
            [extractor.phi_obstacles] if extractor.obstacles else []
        )
        if any(_tanh_mlp(b) is None or len(b) != 4 for b in branches):
            return None
    return CompiledPolicy(extractor, hidden, _linear(policy.action_net))


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _stamp(tensors: tuple) -> tuple[int, ...]:
    """Versions of the policy's tensors.

    Any in-place update (an optimiser step, ``load_state_dict``) changes one, so a
    compiled copy of older weights is never used.
    """
    return tuple(p._version for p in tensors)


def compiled(policy: Any) -> CompiledPolicy | None:
    """The :class:`CompiledPolicy` of ``policy``'s current weights, or ``None``.

    Built on first use and again whenever the weights change in place (an
    optimiser step, ``load_state_dict``: a policy that is still training acts with
    its latest weights); ``None`` as in :func:`compile_policy`. A parameter replaced
    by another tensor object is not seen: build a new controller then.

    Args:
        policy: an SB3 ``ActorCriticPolicy`` (``model.policy``).
    """
    entry = _CACHE.get(policy)
    # The tensors are listed once per policy: walking the modules costs more than a
    # small batch's inference.
    tensors = entry[0] if entry is not None else tuple(policy.parameters())
    stamp = _stamp(tensors)
    if entry is None or entry[1] != stamp:
        entry = (tensors, stamp, compile_policy(policy))
        _CACHE[policy] = entry
    return entry[2]
