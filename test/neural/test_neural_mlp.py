"""MLP barrier (march_ros.neural.mlp): values, analytic gradients, files, bad input."""
import json

import numpy as np
import pytest

from march_ros.neural.mlp import MLP

RNG = np.random.default_rng(7)


def random_mlp(hidden=(8, 6), seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    sizes = [5, *hidden, 1]
    ws = [scale * rng.normal(size=(sizes[k + 1], sizes[k])) for k in range(len(sizes) - 1)]
    bs = [scale * rng.normal(size=sizes[k + 1]) for k in range(len(sizes) - 1)]
    return MLP(ws, bs, x_offset=[5.0, 0.0, 0.0, 0.0], x_scale=[5.0, 8.0, 1.0, 10.0],
               metadata={"seed": 3, "gamma": 0.7, "loss_weights": {"w_s": 1, "w_u": 2, "w_l": 0.5}})


def states(n, rng=RNG):
    lo = np.array([0.0, -8.0, -np.pi, -10.0])
    hi = np.array([10.0, 8.0, np.pi, 10.0])
    return lo + (hi - lo) * rng.random((n, 4))


def test_value_matches_explicit_formula():
    m = random_mlp()
    X = states(50)
    s = np.stack([(X[:, 0] - 5) / 5, X[:, 1] / 8, np.sin(X[:, 2]), np.cos(X[:, 2]), X[:, 3] / 10], 1)
    a = np.tanh(s @ m.weights[0].T + m.biases[0])
    a = np.tanh(a @ m.weights[1].T + m.biases[1])
    ref = (a @ m.weights[2].T + m.biases[2])[:, 0]
    np.testing.assert_allclose(m.value(X), ref, rtol=1e-12, atol=1e-12)
    assert m.value(X).shape == (50,)


@pytest.mark.parametrize("hidden", [(8,), (8, 6), (5, 4, 3)])
def test_gradient_matches_central_differences(hidden):
    m = random_mlp(hidden, seed=len(hidden))
    X = states(40)
    g = m.gradient(X)
    assert g.shape == (40, 4)
    step = 1e-6
    fd = np.empty_like(g)
    for d in range(4):
        e = np.zeros(4)
        e[d] = step
        fd[:, d] = (m.value(X + e) - m.value(X - e)) / (2 * step)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)
    assert np.abs(g).max() > 1e-3  # a non-trivial gradient was checked


def test_periodic_in_phi_with_matching_gradient():
    m = random_mlp()
    X = states(30)
    Y = X.copy()
    Y[:, 2] += 2 * np.pi
    np.testing.assert_allclose(m.value(X), m.value(Y), atol=1e-12)
    np.testing.assert_allclose(m.gradient(X), m.gradient(Y), atol=1e-12)


def test_save_load_roundtrip_without_pickle(tmp_path):
    m = random_mlp()
    p = tmp_path / "net.npz"
    m.save(str(p))
    with np.load(str(p), allow_pickle=False) as z:
        keys = set(z.files)
        meta = json.loads(str(z["metadata"]))
    assert {"W0", "b0", "W1", "b1", "W2", "b2", "x_offset", "x_scale", "metadata"} <= keys
    assert meta["seed"] == 3 and meta["gamma"] == 0.7 and meta["loss_weights"]["w_u"] == 2
    assert meta["architecture"]["layers"] == [5, 8, 6, 1]
    m2 = MLP.load(str(p))
    X = states(100)
    np.testing.assert_array_equal(m.value(X), m2.value(X))
    np.testing.assert_array_equal(m.gradient(X), m2.gradient(X))
    assert m2.gamma == 0.7


def test_shipped_candidate_loads():
    m = MLP.load("config/neural/quadcopter_ncbf.npz")
    assert m.layer_sizes[0] == 5 and m.layer_sizes[-1] == 1
    assert m.gamma is not None and m.gamma > 0
    for key in ("seed", "loss_weights", "architecture"):
        assert key in m.metadata
    h = m.value(states(1000))
    assert (h > 0).any() and (h < 0).any()  # a boundary exists in the domain


def test_bad_input_errors(tmp_path):
    m = random_mlp()
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        m.value(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="W1 must have shape"):
        MLP([np.zeros((4, 5)), np.zeros((1, 3))], [np.zeros(4), np.zeros(1)])
    with pytest.raises(ValueError, match="1 output"):
        MLP([np.zeros((4, 5))], [np.zeros(4)])
    with pytest.raises(ValueError, match="x_scale must be finite and > 0"):
        MLP([np.zeros((1, 5))], [np.zeros(1)], x_scale=[1, 0, 1, 1])
    with pytest.raises(ValueError, match="no such file"):
        MLP.load(str(tmp_path / "missing.npz"))
    np.savez(tmp_path / "bad.npz", foo=np.zeros(2))
    with pytest.raises(ValueError, match="has no W0"):
        MLP.load(str(tmp_path / "bad.npz"))
    np.savez(tmp_path / "obj.npz", W0=np.array([{"a": 1}], dtype=object), b0=np.zeros(1))
    with pytest.raises(ValueError, match="object arrays"):
        MLP.load(str(tmp_path / "obj.npz"))
