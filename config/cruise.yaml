# Active cruise control (thesis 5.1). Every key is documented in docs/problem-files.md;
# the measurements behind these settings are in docs/benchmarks.md.
description: ACC keeps 40 <= r <= 60 m with |u| <= 0.3 g m
system:
  name: cruise                 # built-in system, or 'module:Class'
  params:
    mass: 1650.0               # kg
    u_max: 4855.95             # N, |u| <= u_max (0.3 g m)
    r_min: 40.0                # m, failure below
    r_max: 60.0                # m, failure above
grid:
  lo: [-20.0, 20.0]            # (v [m/s], r [m])
  hi: [20.0, 80.0]
  shape: [75, 75]
nominal:
  type: failure_margin         # l(x) = min(r - r_min, r_max - r)
solver:
  name: march                  # march | global | local
  scheme: weno5                # first | eno2 | weno3 | weno5
  rk_order: 3                  # TVD-RK 1 | 2 | 3
  cfl: 0.75
  eps: 10.5                    # starting band reaches 10.5 m inside the zero level (performance only)
  band_below: 3.0              # band floor 3 m into the failure side (null: |V| < eps as in Algorithm 1)
  outside_cells: 9             # failure side only within 9 cells of the kernel (tube; cells it leaves go to -band_below)
  time_step: local             # each cell its own CFL step
  halo: 1                      # radius-1 dilate(Q_k^-); when no leaks, check the cells whose stencil changed
  tol: 1.0e-3                  # a cell leaks when H_num < -tol
  boundary: linear             # extrapolation past non-periodic grid edges
  dissipation: auto            # numerical Hamiltonian: upwind for scheme first, llf (local Lax-Friedrichs) otherwise
  max_iterations: 20000
