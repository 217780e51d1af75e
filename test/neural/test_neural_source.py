"""MLP nominal CBF source (thesis 5.2.1) and the leakiness report."""
import numpy as np
import pytest

from march_ros.grid import Grid, signed_distance
from march_ros.neural.leakiness import barrier_condition, leakiness
from march_ros.neural.mlp import MLP
from march_ros.neural.source import mlp_initial_values, mlp_values_on_grid
from march_ros.systems.quadcopter import Quadcopter

NET = "config/neural/quadcopter_ncbf.npz"
LO = [0.0, -8.0, -np.pi, -10.0]
HI = [10.0, 8.0, np.pi, 10.0]


def small_grid():
    return Grid(LO, HI, [11, 9, 12, 9], [False, False, True, False])


def z_net(k=1.0):
    """h = tanh(k (z - 5) / 5): zero level set z = 5, dh/dz > 0, independent of the rest."""
    return MLP([np.array([[k, 0, 0, 0, 0.0]]), np.array([[1.0]])], [np.zeros(1), np.zeros(1)],
               [5.0, 0.0, 0.0, 0.0], [5.0, 8.0, 1.0, 10.0], {"gamma": 1.0})


def test_initial_values_are_signed_distance_to_h_negative():
    g = small_grid()
    v = mlp_initial_values(g, NET)
    h = mlp_values_on_grid(g, NET)
    x = np.stack([a.reshape(-1) for a in g.mesh()], axis=1)
    np.testing.assert_array_equal(h.reshape(-1), MLP.load(NET).value(x))
    assert v.shape == g.shape
    np.testing.assert_array_equal(v >= 0, h >= 0)
    np.testing.assert_allclose(v, signed_distance(g, h >= 0))


def test_batches_on_threads_give_the_serial_loop_bit_for_bit(monkeypatch):
    """Uneven batches evaluated on a thread pool fill every cell with exactly what the serial loop over
    the same batches gives (the batch size itself may move the last bit: BLAS blocks by rows)."""
    import march_ros.neural.source as source

    g = small_grid()
    for batch in (1000, 997):
        with monkeypatch.context() as m:
            m.setattr(source, "_cpu_count", lambda: 2)  # the pool, whatever this machine has
            threaded = source.mlp_values_on_grid(g, NET, batch=batch)
        with monkeypatch.context() as m:
            m.setattr(source, "_cpu_count", lambda: 1)
            serial = source.mlp_values_on_grid(g, NET, batch=batch)
        np.testing.assert_array_equal(threaded, serial)
        assert np.isfinite(serial).all()


def test_initial_values_of_a_known_net():
    g = small_grid()
    v = mlp_initial_values(g, z_net())
    z = g.mesh()[0]
    # h >= 0 exactly for z >= 5; distances along z to the other side, less signed_distance's
    # half-cell shift (half the smallest spacing)
    half = 0.5 * g.spacing.min()
    np.testing.assert_allclose(v, np.where(z >= 5, (z - 4) - half, -((5 - z) - half)), atol=1e-12)


def test_source_errors(tmp_path):
    g = small_grid()
    with pytest.raises(ValueError, match="no such file"):
        mlp_initial_values(g, str(tmp_path / "missing.npz"))
    with pytest.raises(ValueError, match="nominal.path"):
        mlp_initial_values(g, "")
    with pytest.raises(ValueError, match="4-D"):
        mlp_initial_values(Grid([0, 0], [1, 1], [3, 3]), NET)
    pos = MLP([np.zeros((1, 5)), np.ones((1, 1))], [np.zeros(1), np.ones(1)])
    with pytest.raises(ValueError, match="no boundary"):
        mlp_initial_values(g, pos)


def test_barrier_condition_is_the_max_over_the_control_box():
    mlp = MLP.load(NET)
    dyn = Quadcopter()
    rng = np.random.default_rng(0)
    X = np.array(LO) + (np.array(HI) - np.array(LO)) * rng.random((500, 4))
    c = barrier_condition(mlp, dyn, X, 0.5)
    h, g = mlp.value_and_gradient(X)
    tmax = dyn.params["T_max"]
    best = np.full(500, -np.inf)
    for u in rng.random((200, 2)) * tmax:
        val = np.array([g[i] @ dyn.dynamics(X[i], u) for i in range(500)]) + 0.5 * h
        assert np.all(val <= c + 1e-9)
    for u in ([0, 0], [0, tmax], [tmax, 0], [tmax, tmax]):
        val = np.array([g[i] @ dyn.dynamics(X[i], u) for i in range(500)]) + 0.5 * h
        best = np.maximum(best, val)
    np.testing.assert_allclose(c, best, atol=1e-9)


def test_leakiness_of_a_known_net_is_one_half():
    # on z = 5, max_u dh/dt = h'(z) v_z: leaky exactly where v_z < 0 -> half of the level set
    out = leakiness(z_net(), Quadcopter(), n_points=4000, delta=0.02, seed=1)
    assert out["points"] == 4000
    assert out["fraction"] == pytest.approx(0.5, abs=0.04)
    proj = leakiness(z_net(), Quadcopter(), n_points=4000, method="project", seed=2)
    assert proj["fraction"] == pytest.approx(0.5, abs=0.04)


def test_leakiness_of_the_shipped_candidate():
    mlp = MLP.load(NET)
    out = leakiness(mlp, Quadcopter(), n_points=5000, delta=0.05, seed=3)
    assert out["points"] == 5000 and out["gamma"] == mlp.gamma
    # recompute on the same points: the report is the count of condition < 0
    rng = np.random.default_rng(3)
    lo, hi = np.array(LO), np.array(HI)
    X = lo + (hi - lo) * rng.random((200_000, 4))
    X = X[np.abs(mlp.value(X)) < 0.05][:5000]
    assert X.shape[0] == 5000
    c = barrier_condition(mlp, Quadcopter(), X, mlp.gamma)
    assert out["leaky"] == int(np.count_nonzero(c < 0))
    assert 0.0 < out["fraction"] < 0.5          # the candidate is leaky, but not useless
    with pytest.raises(ValueError, match="method"):
        leakiness(mlp, Quadcopter(), method="grid")


def test_shipped_report_matches_the_shipped_network():
    import json
    with open("config/neural/quadcopter_ncbf_report.json") as fh:
        rep = json.load(fh)
    mlp = MLP.load(NET)
    assert rep["metadata"]["seed"] == mlp.metadata["seed"]
    assert rep["metadata"]["gamma"] == mlp.gamma
    assert rep["metadata"]["architecture"]["layers"] == mlp.layer_sizes
    lk = rep["leakiness"]
    again = leakiness(mlp, Quadcopter(), n_points=lk["points"], delta=lk["delta"], gamma=lk["gamma"],
                      seed=lk["seed"], method=lk["method"])
    assert again["leaky"] == lk["leaky"] and again["fraction"] == lk["fraction"]
    # the candidate's L = {h < 0} covers (almost all of) the true failure set z < 1 or z > 9
    assert rep["failure_set_check"]["fraction_h_nonneg_in_failure_set"] < 0.01


def test_training_script_reproduces_the_shipped_network(tmp_path):
    import os
    import subprocess
    py = ".venv-train/bin/python"
    if not os.path.exists(py):
        pytest.skip("no .venv-train (torch venv, see requirements-train.txt)")
    out = tmp_path / "net.npz"
    env = dict(os.environ, PYTHONPATH=".")
    subprocess.run([py, "scripts/train_neural_cbf.py", "--out", str(out)], check=True, env=env,
                   capture_output=True, timeout=300)
    a, b = MLP.load(NET), MLP.load(str(out))
    for wa, wb in zip(a.weights + a.biases, b.weights + b.biases):
        np.testing.assert_array_equal(wa, wb)
    assert a.metadata == b.metadata


def test_oracle_command_line(tmp_path, capsys):
    import json

    import yaml

    from march_ros.cli import main
    with open("config/quadcopter.yaml") as fh:
        cfg = yaml.safe_load(fh)
    cfg["grid"]["shape"] = [9, 7, 11, 7]
    p = tmp_path / "q.yaml"
    p.write_text(yaml.safe_dump(cfg))
    assert main(["oracle", "--config", str(p), "--net", NET, "--eps", "1.0", "--depth", "0",
                 "--out", str(tmp_path / "c.npy")]) == 0
    stats = json.loads(capsys.readouterr().out)
    C = np.load(tmp_path / "c.npy")
    assert C.shape == (9, 7, 11, 7) and stats["certified"] == int(C.sum())
    assert stats["grid_shape"] == [9, 7, 11, 7] and stats["cells_checked"] > 0


def test_certify_for_problem_uses_the_march_band():
    import yaml

    from march_ros.neural import certify_for_problem
    from march_ros.problem import RefineProblem
    with open("config/quadcopter.yaml") as fh:
        cfg = yaml.safe_load(fh)
    cfg["grid"]["shape"] = [9, 7, 11, 7]
    prob = RefineProblem.from_dict(cfg)
    v0 = mlp_initial_values(prob.grid, NET)
    C, st = certify_for_problem(prob, NET, depth=0)
    band = prob.settings.in_band(v0.reshape(-1)).reshape(prob.grid.shape)
    assert st["cells_checked"] == int(band.sum()) and not np.any(C & ~band)
    C2, _ = certify_for_problem(prob, MLP.load(NET), values=v0, depth=0)
    np.testing.assert_array_equal(C, C2)
    with pytest.raises(ValueError, match="values shape"):
        certify_for_problem(prob, NET, values=np.zeros((2, 2)))
