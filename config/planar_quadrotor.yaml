# Planar quadrotor in 6-D (x, v_x, z, v_z, phi, omega): the vertical quadcopter of
# config/quadcopter.yaml with the horizontal axis added, kept inside a box in (x, z).
# Every key is documented in docs/problem-files.md; the measurements behind these
# settings are in docs/benchmarks.md (section "Planar quadrotor (6-D)").
#
# V_0 = min(V4(z, v_z, phi, omega), braking margin in (x, v_x), failure margin), where V4 is
# the certified 4-D quadcopter grid refined on the same (z, v_z, phi, omega) axes:
#   march refine --config config/quadcopter.yaml --grid 13,13,13,13 --out out/quadcopter_13.npz
#   march refine --config config/planar_quadrotor.yaml --json
# (for another grid.shape, refine V4 on its last four entries and point nominal.path at it).
description: planar quadrotor keeps -4 <= x <= 4 m and 1 <= z <= 9 m with 0 <= T1, T2 <= 0.75 g m
system:
  name: planar_quadrotor
  params:
    mass: 2.5                  # kg
    Cd_v: 0.25                 # drag on v_x and v_z
    Cd_phi: 0.02255            # rotational drag
    gravity: 9.81              # m/s^2
    Iyy: 1.0                   # kg m^2
    arm: 1.0                   # m, rotor to centre
    T_min: 0.0                 # N
    T_max: 18.39375            # N (0.75 g m)
    x_min: -4.0                # m, failure left of it
    x_max: 4.0                 # m, failure right of it
    z_min: 1.0                 # m, failure below
    z_max: 9.0                 # m, failure above
grid:
  lo: [-5.0, -8.0, 0.0, -8.0, -3.141592653589793, -10.0]   # (x, v_x, z, v_z, phi, omega); phi is periodic
  hi: [5.0, 8.0, 10.0, 8.0, 3.141592653589793, 10.0]       # the last four: config/quadcopter.yaml's
  shape: [13, 13, 13, 13, 13, 13]
nominal:
  type: lifted                 # a value grid on some of the axes, constant along the others
  path: out/quadcopter_13.npz  # the 4-D refined quadcopter grid on the (z, v_z, phi, omega) axes above
  axes: [z, v_z, phi, omega]   # which of this system's axes the file's axes are
  braking:                     # joined with min: distance left to x_min / x_max after braking at accel
    position: x
    velocity: v_x
    lo: -4.0                   # m
    hi: 4.0                    # m
    accel: 5.0                 # m/s^2 (the march removes what this optimistic bound lets in)
solver:
  name: march
  scheme: weno5
  rk_order: 1                  # forward Euler: one Hamiltonian per step (docs/decisions/0002-rk1-neural.md)
  cfl: 0.9                     # Courant number; forward Euler with a monotone scheme is stable up to 1
  eps: 4.5                     # starting band |V| < 4.5 (performance only)
  band_below: null             # symmetric band, as in Algorithm 1 (auto: 2.4-7x fewer Hamiltonians, but the filter
                               # fails more often on the shallower failure side: docs/benchmarks.md, Planar quadrotor)
  time_step: uniform           # one CFL step per iteration
  halo: 1                      # radius-1 dilate(Q_k^-); when no leaks, check the cells whose stencil changed since their last evaluation
  tol: 1.0e-3
  boundary: linear
  dissipation: auto            # upwind for scheme first, llf (local Lax-Friedrichs) otherwise
  max_iterations: 20000
