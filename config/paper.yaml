# The paper scenario (docs/model.md section 7) for belt_plant, belt_mpc and belt_smc.
# Damping convention: physical (d = +1, dissipative; the default). Use wrist_belt.yaml or set
# damping: as_printed (d = -1, paper eq. 11 as printed) for the variant.
# Doubles carry a decimal point (a YAML 1 for a double parameter fails at startup).
/**:
  ros__parameters:
    # Model shared by every node (the controllers predict with it; all read-only).
    plant_set: paper          # paper: the coefficients below; wrist_belt: physical.*
    damping: physical         # physical (d = +1) | as_printed (d = -1)
    u_max: 5.0                # N*m, |u| <= u_max (paper Table 1)
    omega0_sq: 25.0           # 1/s^2 (omega0 = 5 rad/s; assumption)
    mu: 1.0                   # 1/s (paper Table 1)
    k2: 2.5                   # 1/(rad*s^2) (assumption)
    k3: 2.5                   # 1/(rad^2*s^2) (assumption)
    b: 1.0                    # 1/(kg*m^2), input gain 1/J1
    b_load: 1.0               # 1/(kg*m^2), load-torque gain r2/(r1*J2)

belt_plant:
  ros__parameters:
    rate_hz: 1000.0           # Hz, plant tick (dt = 1 ms)
    substeps: 10              # RK4 steps per tick
    active_controller: mpc    # mpc | smc | none (live)
    command_timeout: 0.05     # s, watchdog on the active command's stamp (live)
    initial_alpha: 1.0471975511965976   # rad (pi/3), initial and reset state (live)
    initial_alpha_dot: -2.0   # rad/s
    load_step_torque: 0.0     # N*m (live)
    load_step_time: 0.0       # s, plant time (live)
    drive_sine_amplitude: 0.0 # N*m (live)
    drive_sine_frequency: 0.0 # Hz (live)
    drive_sine_phase: 0.0     # rad (live)
    alpha_std: 0.0            # rad, measurement noise (live)
    alpha_dot_std: 0.0        # rad/s (live)
    noise_seed: 0
    publish_clock: false      # true: /clock carries the simulation time
    lockstep: false           # true: deterministic, faster than real time (see docs/nodes.md)
    control_rate_hz: 100.0    # Hz, control instants the lockstep plant waits for
    lockstep_duration: 0.0    # s of sim time, 0.0 = run forever
    diagnostics_period: 1.0   # s

belt_mpc:
  ros__parameters:
    rate_hz: 100.0            # Hz, Ts = 10 ms (model.md 7); ts = 1/rate_hz
    autostart: true
    state_timeout: 0.05       # s, older state -> safe torque (live)
    reference_alpha: 0.0      # rad (live)
    # paper: model.md 7 exactly (N = 5, Q = diag(100, 100), F = diag(0.1, 0.1), R = 0.1,
    # |alpha| <= pi and |alpha_dot| <= 5 soft, |du| <= 100, OSQP eps 1e-5);
    # recommended: Riccati terminal cost, N = 20 (docs/mpc.md). The values come from the
    # core presets; any field given here (horizon, q_alpha, q_alpha_dot, terminal, f_alpha,
    # f_alpha_dot, r_du, alpha_max, alpha_dot_max, du_max, eps_abs, eps_rel, max_iter,
    # time_limit, ...) overrides the preset's value.
    preset: paper             # paper | recommended (live; rewrites every tuning value)

belt_smc:
  ros__parameters:
    rate_hz: 100.0            # Hz, Ts = 10 ms, the same as the MPC
    autostart: true
    state_timeout: 0.05       # s (live)
    reference_alpha: 0.0      # rad (live)
    # paper: lambda_ = 0.5 1/s, eta = 2 rad/s^2, phi = 0.1 rad/s (model.md 5);
    # tuned: fastest 2 % settling within |u| <= 5 (docs/smc.md). Fields given here
    # (lambda_, eta, phi, du_max) override the preset's value.
    preset: paper             # paper | tuned (live)
