#!/usr/bin/env python3
"""Train the deliberately leaky neural CBF candidate for the vertical quadcopter.

Runs in the torch venv (not the project's .venv):

    python3 -m venv .venv-train && .venv-train/bin/pip install -r requirements-train.txt
    PYTHONPATH=. .venv-train/bin/python scripts/train_neural_cbf.py            # seed 0, ~1 min CPU

Steps (thesis section 3.3 / 5.2.1, with a hand-written policy instead of SAC):
1. Nominal hover policy pi(x): saturated PD on z to 5 m (thrust / cos phi) and PD on phi to 0
   (differential thrust), each rotor clipped to [T_min, T_max].
2. Random initial states, uniform in the domain z [0,10], v_z [-8,8], phi [-pi,pi), omega [-10,10];
   closed-loop trajectories simulated (vectorised RK4) for ``--horizon`` s.
3. States of trajectories that ever leave 1 <= z <= 9 -> X_u; of trajectories that stay -> X_s
   (recorded every ``--record-every`` steps, kept when inside the domain box).
4. MLP h (tanh, default 2 x 32) on the features (z, v_z, sin phi, cos phi, omega) trained with the
   loss of eq. 3.9,
       w_s mean relu(m_s - h(X_s)) + w_u mean relu(m_u + h(X_u))
       + w_l mean relu(m_l - L_f h(X_s) - gamma h(X_s)),
   L_f h = grad h . f(x, pi(x)) under the fixed policy. The margins m_* are an addition (the thesis
   uses 0, for which h = 0 is a global minimiser); they are recorded in the metadata.
   Few epochs on purpose: the candidate is meant to be leaky.
5. Saves config/neural/quadcopter_ncbf.npz (march_ros.neural.mlp.MLP format) and a JSON report
   next to it (data set sizes, final losses, label accuracy, leakiness).
Fixed seed, one torch thread, float64: the same command reproduces the same file.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from march_ros.neural.leakiness import leakiness  # noqa: E402  (numpy only)
from march_ros.neural.mlp import MLP  # noqa: E402
from march_ros.systems.quadcopter import Quadcopter  # noqa: E402

DOMAIN_LO = np.array([0.0, -8.0, -np.pi, -10.0])
DOMAIN_HI = np.array([10.0, 8.0, np.pi, 10.0])
X_OFFSET = np.array([5.0, 0.0, 0.0, 0.0])
X_SCALE = np.array([5.0, 8.0, 1.0, 10.0])


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="config/neural/quadcopter_ncbf.npz")
    p.add_argument("--n-init", type=int, default=20000, help="number of simulated trajectories")
    p.add_argument("--horizon", type=float, default=3.0, help="simulated seconds per trajectory")
    p.add_argument("--dt", type=float, default=0.02, help="RK4 step [s]")
    p.add_argument("--n-failure", type=int, default=20000,
                   help="extra X_u states drawn uniformly in the failure set (z < z_min or z > z_max)")
    p.add_argument("--record-every", type=int, default=5, help="record a state every this many steps")
    p.add_argument("--hidden", type=int, nargs="+", default=[32, 32])
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--batch", type=int, default=2048)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--gamma", type=float, default=1.0)
    p.add_argument("--w-s", type=float, default=1.0)
    p.add_argument("--w-u", type=float, default=1.0)
    p.add_argument("--w-l", type=float, default=1.0)
    p.add_argument("--m-s", type=float, default=0.1, help="safe-set hinge margin")
    p.add_argument("--m-u", type=float, default=0.1, help="unsafe-set hinge margin")
    p.add_argument("--m-l", type=float, default=0.0, help="derivative-condition hinge margin")
    p.add_argument("--kp-z", type=float, default=1.5)
    p.add_argument("--kd-z", type=float, default=2.0)
    p.add_argument("--kp-phi", type=float, default=20.0)
    p.add_argument("--kd-phi", type=float, default=8.0)
    return p.parse_args(argv)


class Plant:
    """Quadcopter closed loop under the PD hover policy, in torch (float64)."""

    def __init__(self, params: dict, gains: dict):
        self.p = params
        self.k = gains

    def policy(self, x):
        p, k = self.p, self.k
        z, vz, phi, om = x.unbind(-1)
        phi_w = torch.remainder(phi + np.pi, 2 * np.pi) - np.pi
        a_cmd = k["kp_z"] * (5.0 - z) - k["kd_z"] * vz
        c = torch.cos(phi_w)
        total = torch.where(c > 0.3, p["mass"] * (p["gravity"] + a_cmd) / c.clamp(min=0.3),
                            torch.full_like(c, p["mass"] * p["gravity"]))
        torque = p["Iyy"] * (-k["kp_phi"] * phi_w - k["kd_phi"] * om)
        diff = torque / p["arm"]
        t1 = (0.5 * (total - diff)).clamp(p["T_min"], p["T_max"])
        t2 = (0.5 * (total + diff)).clamp(p["T_min"], p["T_max"])
        return t1, t2

    def f_closed(self, x):
        p = self.p
        z, vz, phi, om = x.unbind(-1)
        t1, t2 = self.policy(x)
        return torch.stack([vz,
                            (t1 + t2) * torch.cos(phi) / p["mass"] - p["Cd_v"] / p["mass"] * vz - p["gravity"],
                            om,
                            (t2 - t1) * p["arm"] / p["Iyy"] - p["Cd_phi"] / p["Iyy"] * om], dim=-1)

    def rk4(self, x, dt):
        k1 = self.f_closed(x)
        k2 = self.f_closed(x + 0.5 * dt * k1)
        k3 = self.f_closed(x + 0.5 * dt * k2)
        k4 = self.f_closed(x + dt * k3)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate(plant: Plant, x0: torch.Tensor, horizon: float, dt: float, every: int):
    """Trajectories from x0 (N, 4): recorded states (T, N, 4) and a per-trajectory 'violated' flag."""
    steps = int(round(horizon / dt))
    x = x0.clone()
    zmin, zmax = plant.p["z_min"], plant.p["z_max"]
    violated = (x[:, 0] < zmin) | (x[:, 0] > zmax)
    rec = [x.clone()]
    for s in range(1, steps + 1):
        x = plant.rk4(x, dt)
        violated |= (x[:, 0] < zmin) | (x[:, 0] > zmax)
        if s % every == 0:
            rec.append(x.clone())
    return torch.stack(rec), violated


def features(x: torch.Tensor) -> torch.Tensor:
    off = torch.as_tensor(X_OFFSET)
    sc = torch.as_tensor(X_SCALE)
    return torch.stack([(x[:, 0] - off[0]) / sc[0], (x[:, 1] - off[1]) / sc[1], torch.sin(x[:, 2]),
                        torch.cos(x[:, 2]), (x[:, 3] - off[3]) / sc[3]], dim=1)


def build_net(hidden):
    layers, n_in = [], 5
    for h in hidden:
        layers += [torch.nn.Linear(n_in, h), torch.nn.Tanh()]
        n_in = h
    layers.append(torch.nn.Linear(n_in, 1))
    return torch.nn.Sequential(*layers).double()


def main(argv=None) -> int:
    a = parse_args(argv)
    t_start = time.time()
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(a.seed)
    system = Quadcopter()
    gains = {"kp_z": a.kp_z, "kd_z": a.kd_z, "kp_phi": a.kp_phi, "kd_phi": a.kd_phi}
    plant = Plant(system.params, gains)

    # ---- data ---------------------------------------------------------------
    x0 = torch.as_tensor(DOMAIN_LO + (DOMAIN_HI - DOMAIN_LO) * rng.random((a.n_init, 4)))
    with torch.no_grad():
        traj, violated = simulate(plant, x0, a.horizon, a.dt, a.record_every)
    states = traj.clone()
    states[..., 2] = torch.remainder(states[..., 2] + np.pi, 2 * np.pi) - np.pi
    inside = torch.ones(states.shape[:2], dtype=torch.bool)
    for d in (0, 1, 3):
        inside &= (states[..., d] >= DOMAIN_LO[d]) & (states[..., d] <= DOMAIN_HI[d])
    lab_unsafe = violated.unsqueeze(0).expand_as(inside)
    xs = states[inside & ~lab_unsafe]
    xu = states[inside & lab_unsafe]
    # states in the failure set itself violate at t = 0: trajectories of length zero, labelled unsafe
    xf = DOMAIN_LO + (DOMAIN_HI - DOMAIN_LO) * rng.random((a.n_failure, 4))
    zmin, zmax = system.params["z_min"], system.params["z_max"]
    top = rng.random(a.n_failure) < 0.5
    xf[:, 0] = np.where(top, zmax + (DOMAIN_HI[0] - zmax) * rng.random(a.n_failure),
                        DOMAIN_LO[0] + (zmin - DOMAIN_LO[0]) * rng.random(a.n_failure))
    xu = torch.cat([xu, torch.as_tensor(xf)])
    print(f"trajectories: {a.n_init}, safe {int((~violated).sum())}, unsafe {int(violated.sum())}; "
          f"states X_s {xs.shape[0]}, X_u {xu.shape[0]}", flush=True)

    # ---- training -----------------------------------------------------------
    net = build_net(a.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    fs_all = plant.f_closed(xs).detach()
    ns, nu = xs.shape[0], xu.shape[0]
    batches = max(1, ns // a.batch)
    history = []
    for ep in range(a.epochs):
        perm_s = torch.randperm(ns)
        perm_u = torch.randint(0, nu, (batches * a.batch,))
        tot = np.zeros(4)
        for b in range(batches):
            ids = perm_s[b * a.batch:(b + 1) * a.batch]
            idu = perm_u[b * a.batch:(b + 1) * a.batch]
            x_s = xs[ids].clone().requires_grad_(True)
            h_s = net(features(x_s))[:, 0]
            grad = torch.autograd.grad(h_s.sum(), x_s, create_graph=True)[0]
            lfh = (grad * fs_all[ids]).sum(dim=1)
            h_u = net(features(xu[idu]))[:, 0]
            l_s = torch.relu(a.m_s - h_s).mean()
            l_u = torch.relu(a.m_u + h_u).mean()
            l_l = torch.relu(a.m_l - lfh - a.gamma * h_s).mean()
            loss = a.w_s * l_s + a.w_u * l_u + a.w_l * l_l
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += [loss.item(), l_s.item(), l_u.item(), l_l.item()]
        tot /= batches
        history.append(tot.tolist())
        print(f"epoch {ep + 1}/{a.epochs}: loss {tot[0]:.4f} (safe {tot[1]:.4f}, unsafe {tot[2]:.4f}, "
              f"derivative {tot[3]:.4f})", flush=True)
    train_s = time.time() - t_start

    # ---- export ---------------------------------------------------------------
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    meta = {"seed": a.seed, "gamma": a.gamma,
            "loss_weights": {"w_s": a.w_s, "w_u": a.w_u, "w_l": a.w_l},
            "loss_margins": {"m_s": a.m_s, "m_u": a.m_u, "m_l": a.m_l},
            "architecture": {"layers": [5] + list(a.hidden) + [1], "activation": "tanh", "output": "linear",
                             "features": "z,v_z,sin_phi,cos_phi,omega"},
            "training": {"epochs": a.epochs, "batch": a.batch, "lr": a.lr, "optimizer": "Adam",
                         "n_init": a.n_init, "horizon": a.horizon, "dt": a.dt, "record_every": a.record_every,
                         "torch": torch.__version__},
            "policy": {"type": "saturated PD hover (z -> 5 m, phi -> 0)", **gains},
            "system": system.params}
    mlp = MLP([m.weight.detach().numpy() for m in lin], [m.bias.detach().numpy() for m in lin],
              X_OFFSET, X_SCALE, meta)
    out = a.out
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    mlp.save(out)
    # ---- report ----------------------------------------------------------------
    hs = mlp.value(xs.numpy())
    hu = mlp.value(xu.numpy())
    # the candidate's L = {h < 0} should contain the true failure set: sampled check
    xchk = DOMAIN_LO + (DOMAIN_HI - DOMAIN_LO) * np.random.default_rng(a.seed + 1).random((200000, 4))
    fail = (xchk[:, 0] < zmin) | (xchk[:, 0] > zmax)
    hchk = mlp.value(xchk)
    leak = leakiness(mlp, system, n_points=20000, delta=0.05, gamma=a.gamma, seed=a.seed)
    report = {"file": os.path.basename(out), "seed": a.seed, "command": "scripts/train_neural_cbf.py "
              + " ".join(argv if argv is not None else sys.argv[1:]),
              "trajectories": {"total": a.n_init, "safe": int((~violated).sum()), "unsafe": int(violated.sum())},
              "states": {"X_s": ns, "X_u": nu},
              "label_accuracy": {"X_s_h_nonneg": float(np.mean(hs >= 0)), "X_u_h_neg": float(np.mean(hu < 0))},
              "failure_set_check": {"samples": int(fail.sum()),
                                    "fraction_h_nonneg_in_failure_set": float(np.mean(hchk[fail] >= 0)),
                                    "fraction_h_nonneg_in_safe_strip": float(np.mean(hchk[~fail] >= 0))},
              "loss_history": history, "final_loss": history[-1] if history else None,
              "seconds": round(train_s, 1),
              "leakiness": leak, "metadata": meta}
    rpath = os.path.splitext(out)[0] + "_report.json"
    with open(rpath, "w") as fh:
        json.dump(report, fh, indent=1, sort_keys=True)
    print(f"saved {out} and {rpath}; train {train_s:.1f} s; leaky fraction {leak['fraction']:.4f} "
          f"of {leak['points']} near-boundary points", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
