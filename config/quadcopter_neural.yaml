# Vertical quadcopter refined from the shipped leaky neural CBF (thesis 5.2).
# Every key is documented in config/README.md.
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
  rk_order: 1                  # steady-state iteration: RK3 gives the same fixed-point equation at 2.5x the Hamiltonians (kernel IoU 0.985 RK1 vs RK3, 31x25x41x25)
  cfl: 0.75
  eps: 1.5
  band_below: null             # symmetric band: IoU vs global 0.988 (0.966 with band_below 0.5), measured on 31x25x41x25
  time_step: local             # IoU 0.9989 vs uniform steps (21x17x31x17), 2.4x fewer Hamiltonians
  tol: 1.0e-3
  halo: 1                      # radius-1 halos, then checks of the cells whose stencil changed: 32% fewer Hamiltonians on 75x41x75x41 than halo null
  boundary: linear
  dissipation: auto
  max_iterations: 20000
