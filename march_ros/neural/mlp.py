"""A small tanh MLP barrier ``h(x)`` in plain numpy (no torch at run time).

State ``x = (z, v_z, phi, omega)`` (the quadcopter layout; any 4-D state whose
axis 2 is a periodic angle works). The network does not see ``phi`` itself but
the feature vector

    s(x) = ((z - o_0) / k_0, (v_z - o_1) / k_1, sin phi, cos phi, (omega - o_3) / k_3)

with ``o = x_offset``, ``k = x_scale`` (their entry 2 is unused and stored as
0 / 1). So ``h`` is smooth and exactly ``2 pi``-periodic in ``phi``, and every
gradient returned here is with respect to the state coordinates
``(z, v_z, phi, omega)`` (chain rule through the features), not the features.

Layers: ``a_0 = s(x)``, ``a_{k+1} = tanh(W_k a_k + b_k)`` for the hidden layers,
``h = W_L a_L + b_L`` (linear scalar output). ``W_k`` has shape ``(out, in)``
(the PyTorch ``nn.Linear`` layout).

File format (``save`` / ``load``): an ``.npz`` loadable with
``np.load(allow_pickle=False)`` holding ``W0, b0, W1, b1, ...`` (float64),
``x_offset``, ``x_scale`` (shape (4,)), ``feature_map`` (the string
``"z,v_z,sin_phi,cos_phi,omega"``) and ``metadata`` (a JSON string: training
seed, gamma, loss weights, architecture, ...).
"""
from __future__ import annotations

import json
from typing import Sequence

import numpy as np

__all__ = ["MLP", "FEATURE_MAP", "features", "feature_jacobian"]

FEATURE_MAP = "z,v_z,sin_phi,cos_phi,omega"
STATE_DIM = 4
FEATURE_DIM = 5


def _check_states(X, what: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1 and X.shape[0] == STATE_DIM:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != STATE_DIM:
        raise ValueError(f"MLP: {what} must have shape (N, {STATE_DIM}) (columns z, v_z, phi, omega), "
                         f"got {X.shape}")
    return X


def features(X: np.ndarray, x_offset: np.ndarray, x_scale: np.ndarray) -> np.ndarray:
    """Network input ``s(x)`` of states ``X`` (N, 4) -> (N, 5)."""
    z = (X[:, 0] - x_offset[0]) / x_scale[0]
    v = (X[:, 1] - x_offset[1]) / x_scale[1]
    w = (X[:, 3] - x_offset[3]) / x_scale[3]
    return np.stack([z, v, np.sin(X[:, 2]), np.cos(X[:, 2]), w], axis=1)


def feature_jacobian(X: np.ndarray, x_scale: np.ndarray) -> np.ndarray:
    """``d s / d x`` at each state: shape (N, 5, 4)."""
    n = X.shape[0]
    J = np.zeros((n, FEATURE_DIM, STATE_DIM))
    J[:, 0, 0] = 1.0 / x_scale[0]
    J[:, 1, 1] = 1.0 / x_scale[1]
    J[:, 2, 2] = np.cos(X[:, 2])
    J[:, 3, 2] = -np.sin(X[:, 2])
    J[:, 4, 3] = 1.0 / x_scale[3]
    return J


class MLP:
    """tanh hidden layers, linear scalar output, on the features ``s(x)``.

    Args:
        weights: ``[W0, W1, ..., WL]``; ``W0`` is (H0, 5), ``WL`` is (1, H_{L-1}).
        biases: ``[b0, ..., bL]`` matching the weights' output sizes.
        x_offset, x_scale: state normalisation, shape (4,) (entry 2 unused).
        metadata: free-form JSON-serialisable dict (seed, gamma, loss weights, ...).
    """

    def __init__(self, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray],
                 x_offset=None, x_scale=None, metadata: dict | None = None):
        if len(weights) < 1 or len(weights) != len(biases):
            raise ValueError(f"MLP: need as many bias vectors as weight matrices (>= 1), got "
                             f"{len(weights)} weights and {len(biases)} biases")
        self.weights = [np.array(w, dtype=np.float64) for w in weights]
        self.biases = [np.array(b, dtype=np.float64).reshape(-1) for b in biases]
        n_in = FEATURE_DIM
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or w.shape[1] != n_in:
                raise ValueError(f"MLP: W{k} must have shape (out, {n_in}), got {w.shape}")
            if b.shape != (w.shape[0],):
                raise ValueError(f"MLP: b{k} must have shape ({w.shape[0]},), got {b.shape}")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"MLP: W{k}/b{k} contain NaN or inf; retrain or fix the file")
            n_in = w.shape[0]
        if n_in != 1:
            raise ValueError(f"MLP: the last layer must have 1 output (scalar h), got {n_in}")
        self.x_offset = np.zeros(STATE_DIM) if x_offset is None else np.array(x_offset, dtype=np.float64)
        self.x_scale = np.ones(STATE_DIM) if x_scale is None else np.array(x_scale, dtype=np.float64)
        if self.x_offset.shape != (STATE_DIM,) or self.x_scale.shape != (STATE_DIM,):
            raise ValueError(f"MLP: x_offset and x_scale must have shape ({STATE_DIM},), got "
                             f"{self.x_offset.shape} and {self.x_scale.shape}")
        if not np.all(np.isfinite(self.x_scale)) or np.any(self.x_scale <= 0):
            raise ValueError(f"MLP: x_scale must be finite and > 0, got {self.x_scale.tolist()}")
        self.metadata = dict(metadata or {})

    # ---- shape ------------------------------------------------------------
    @property
    def layer_sizes(self) -> list[int]:
        """``[5, H0, H1, ..., 1]``."""
        return [FEATURE_DIM] + [w.shape[0] for w in self.weights]

    @property
    def gamma(self) -> float | None:
        """The class-K rate the network was trained with (metadata), if any."""
        g = self.metadata.get("gamma")
        return None if g is None else float(g)

    # ---- evaluation ---------------------------------------------------------
    def _forward(self, X: np.ndarray):
        a = features(X, self.x_offset, self.x_scale)
        acts = []
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            a = np.tanh(a @ w.T + b)
            acts.append(a)
        out = a @ self.weights[-1].T + self.biases[-1]
        return out[:, 0], acts

    def value(self, X) -> np.ndarray:
        """``h`` at states ``X`` (N, 4) -> (N,)."""
        X = _check_states(X)
        return self._forward(X)[0]

    def values_of_batches(self, batches: list, tanh_map=map, scratch: list | None = None) -> list:
        """``[value(X) for X in batches]``, the same values bit for bit, layer by layer over the batches.

        Each batch's products are computed as :meth:`value` computes them, in this thread; the tanh of
        each layer's batches goes through ``tanh_map(fn, arrays)`` (e.g. a thread pool's ``map``: numpy's
        tanh releases the GIL, and it is most of the time of a small network). ``scratch``: a list this
        method keeps two float buffers per batch in between calls, so that repeated calls do not
        allocate (and fault in) the activations again."""
        scratch = [] if scratch is None else scratch
        width = max(w.shape[0] for w in self.weights[:-1]) if len(self.weights) > 1 else 1
        acts = []
        for k, X in enumerate(batches):
            X = _check_states(X)
            if len(scratch) <= k or scratch[k][0].size < X.shape[0] * width:
                scratch[k:k + 1] = [(np.empty(X.shape[0] * width), np.empty(X.shape[0] * width))]
            acts.append(features(X, self.x_offset, self.x_scale))
        for layer, (w, b) in enumerate(zip(self.weights[:-1], self.biases[:-1])):
            nxt = []
            for k, a in enumerate(acts):
                z = scratch[k][layer % 2][:a.shape[0] * w.shape[0]].reshape(a.shape[0], w.shape[0])
                np.matmul(a, w.T, out=z)
                np.add(z, b, out=z)
                nxt.append(z)
            acts = nxt
            list(tanh_map(lambda z: np.tanh(z, out=z), acts))
        return [(a @ self.weights[-1].T + self.biases[-1])[:, 0] for a in acts]

    def value_and_gradient(self, X) -> tuple[np.ndarray, np.ndarray]:
        """``h`` (N,) and ``dh/dx`` (N, 4) w.r.t. ``(z, v_z, phi, omega)``."""
        X = _check_states(X)
        h, acts = self._forward(X)
        delta = np.broadcast_to(self.weights[-1], (X.shape[0], self.weights[-1].shape[1]))
        for k in range(len(acts) - 1, -1, -1):
            delta = (delta * (1.0 - acts[k] ** 2)) @ self.weights[k]
        # delta = dh/ds (N, 5); chain through the features
        J = feature_jacobian(X, self.x_scale)
        return h, np.einsum("nf,nfd->nd", delta, J)

    def gradient(self, X) -> np.ndarray:
        """``dh/dx`` at states ``X`` (N, 4) -> (N, 4), analytic backpropagation."""
        return self.value_and_gradient(X)[1]

    # ---- files ------------------------------------------------------------
    def save(self, path: str) -> None:
        """Write the ``.npz`` described in the module docstring."""
        arrays = {}
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"W{k}"] = w
            arrays[f"b{k}"] = b
        arrays["x_offset"] = self.x_offset
        arrays["x_scale"] = self.x_scale
        arrays["feature_map"] = np.array(FEATURE_MAP)
        meta = dict(self.metadata)
        meta.setdefault("architecture", {"layers": self.layer_sizes, "activation": "tanh",
                                         "output": "linear", "features": FEATURE_MAP})
        arrays["metadata"] = np.array(json.dumps(meta, sort_keys=True))
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str) -> "MLP":
        """Read an ``.npz`` written by :meth:`save` (``allow_pickle=False``)."""
        try:
            z = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise ValueError(f"MLP: no such file {path!r}; give the .npz written by "
                             "scripts/train_neural_cbf.py (e.g. config/neural/quadcopter_ncbf.npz)") from None
        except ValueError as exc:
            raise ValueError(f"MLP: {path!r} is not a plain .npz ({exc}); re-save it with MLP.save") from None
        with z:
            try:
                return cls._from_npz(z, path)
            except ValueError as exc:
                if "allow_pickle" in str(exc) or "Object arrays" in str(exc):
                    raise ValueError(f"MLP: {path!r} holds object arrays, which are refused "
                                     "(allow_pickle=False); re-save plain float arrays with MLP.save") from None
                raise

    @classmethod
    def _from_npz(cls, z, path: str) -> "MLP":
        keys = set(z.files)
        if "W0" not in keys:
            raise ValueError(f"MLP: {path!r} has no W0; expected keys W0, b0, W1, b1, ..., "
                             "x_offset, x_scale, metadata")
        fm = str(z["feature_map"]) if "feature_map" in keys else FEATURE_MAP
        if fm != FEATURE_MAP:
            raise ValueError(f"MLP: {path!r} has feature_map {fm!r}; this loader knows {FEATURE_MAP!r}")
        weights, biases = [], []
        k = 0
        while f"W{k}" in keys:
            if f"b{k}" not in keys:
                raise ValueError(f"MLP: {path!r} has W{k} but no b{k}")
            weights.append(z[f"W{k}"])
            biases.append(z[f"b{k}"])
            k += 1
        meta = json.loads(str(z["metadata"])) if "metadata" in keys else {}
        off = z["x_offset"] if "x_offset" in keys else None
        sc = z["x_scale"] if "x_scale" in keys else None
        return cls(weights, biases, off, sc, meta)
