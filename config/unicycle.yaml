# Unicycle ground robot in a 4 m x 4 m room with a round obstacle. Every key is documented
# in docs/problem-files.md.
description: unicycle (TurtleBot3-like speeds, least forward speed 0.1 m/s) keeps off the walls and the obstacles
system:
  name: unicycle
  params:
    v_min: 0.1                 # m/s, least forward speed (it cannot stop)
    v_max: 0.22                # m/s, TurtleBot3 Burger
    omega_max: 0.4             # rad/s, turn rate limit (tightest circle v_min / omega_max = 0.25 m)
    x_lo: -2.0                 # m, workspace walls
    x_hi: 2.0
    y_lo: -2.0
    y_hi: 2.0
grid:
  lo: [-2.2, -2.2, -3.141592653589793]   # (x [m], y [m], theta [rad], periodic)
  hi: [2.2, 2.2, 3.141592653589793]
  shape: [101, 101, 64]
nominal:
  type: obstacles              # l(x) = min(distance to the walls, signed distance to the obstacles)
  axes: [x, y]                 # the plane the obstacles live in
  obstacles:
    - name: pillar
      circle: {center: [0.6, 0.0], radius: 0.3}
solver:
  name: march
  scheme: weno5
  rk_order: 1                  # forward Euler: one Hamiltonian per step (docs/decisions/0002-rk1-neural.md)
  cfl: 0.75
  eps: 0.3                     # starting band (performance only)
  band_below: 0.3
  time_step: local
  halo: 1
  tol: 1.0e-3
  value_cap: 0.5               # start from min(l, 0.5): same kernel; only values below 0.5 are resolved (the
                               # filter's QP binds below about 0.36 with gamma 1), see docs/numerics.md
  boundary: linear
  dissipation: auto
  max_iterations: 20000
