# Vertical quadcopter (thesis 5.2). Every key is documented in docs/problem-files.md;
# the measurements behind these settings are in docs/benchmarks.md.
description: planar quadcopter keeps 1 <= z <= 9 m with 0 <= T1, T2 <= 0.75 g m
system:
  name: quadcopter
  params:
    mass: 2.5                  # kg
    Cd_v: 0.25                 # vertical drag
    Cd_phi: 0.02255            # rotational drag
    gravity: 9.81              # m/s^2
    Iyy: 1.0                   # kg m^2
    arm: 1.0                   # m, rotor to centre
    T_min: 0.0                 # N
    T_max: 18.39375            # N (0.75 g m)
    z_min: 1.0                 # m, failure below
    z_max: 9.0                 # m, failure above
grid:
  lo: [0.0, -8.0, -3.141592653589793, -10.0]   # (z, v_z, phi, omega); phi is periodic
  hi: [10.0, 8.0, 3.141592653589793, 10.0]
  shape: [31, 25, 41, 25]
nominal:
  type: failure_margin         # l(x) = min(z - z_min, z_max - z)
solver:
  name: march
  scheme: weno5
  rk_order: 1                  # forward Euler: one Hamiltonian per step (docs/decisions/0002-rk1-neural.md)
  cfl: 0.9                     # Courant number; forward Euler with a monotone scheme is stable up to 1
  eps: 4.5                     # starting band |V| < 4.5 (performance only)
  band_below: null             # symmetric band, as in Algorithm 1
  time_step: uniform           # one CFL step per iteration (per-cell steps stop at a smaller kernel here, docs/numerics.md)
  halo: 1                      # radius-1 dilate(Q_k^-); when no leaks, check the cells whose stencil changed since their last evaluation
  tol: 1.0e-3
  boundary: linear
  dissipation: auto            # upwind for scheme first, llf (local Lax-Friedrichs) otherwise
  max_iterations: 20000
