# Vertical quadcopter refined from the shipped leaky neural CBF (thesis 5.2).
# Every key is documented in docs/problem-files.md; the measurements behind these
# settings are in docs/benchmarks.md.
description: planar quadcopter, V_0 = signed distance to L = {h < 0} of config/neural/quadcopter_ncbf.npz
system:
  name: quadcopter
  params: {mass: 2.5, Cd_v: 0.25, Cd_phi: 0.02255, gravity: 9.81, Iyy: 1.0, arm: 1.0,
           T_min: 0.0, T_max: 18.39375, z_min: 1.0, z_max: 9.0}
grid:
  lo: [0.0, -8.0, -3.141592653589793, -10.0]
  hi: [10.0, 8.0, 3.141592653589793, 10.0]
  shape: [31, 25, 41, 25]
nominal:
  type: mlp
  path: neural/quadcopter_ncbf.npz   # relative paths are also looked up next to the shipped configs
solver:
  name: march
  scheme: weno5
  rk_order: 1                  # forward Euler: one Hamiltonian per step (docs/decisions/0002-rk1-neural.md)
  cfl: 0.75
  eps: 1.5                     # starting band |V| < 1.5 (performance only)
  band_below: null             # symmetric band, as in Algorithm 1
  time_step: local             # each cell its own CFL step
  tol: 1.0e-3
  halo: 1                      # radius-1 dilate(Q_k^-); when no leaks, check the cells whose stencil changed
  boundary: linear
  dissipation: auto
  max_iterations: 20000
