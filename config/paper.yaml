# The paper scenario (docs/model.md section 7) for belt_plant, belt_mpc and belt_smc.
# Damping convention: physical (d = +1, dissipative; the default). Use wrist_belt.yaml or set
# damping: as_printed (d = -1, paper eq. 11 as printed) for the variant.
# Doubles carry a decimal point (a YAML 1 for a double parameter fails at startup).
#
# Every value is under /** (docs/nodes.md, "Parameter precedence"), so what a ROS user types
# after this file wins: `--ros-args --params-file paper.yaml -p preset:=recommended` and the
# launch arguments. A node ignores the values it does not declare (belt_plant has no preset).
# Values that differ between nodes under the same name are not here; they are the nodes'
# defaults: rate_hz (belt_plant 1000.0 Hz, dt = 1 ms; belt_mpc and belt_smc 100.0 Hz,
# Ts = 10 ms, model.md 7) and substeps (10 RK4 steps per plant tick). Set one node's value
# with `-p belt_mpc:rate_hz:=250.0`, or run that node with its own file.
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

    # Lockstep: the plant AND both controllers read it (one value: the whole graph or none).
    lockstep: false           # true: deterministic, faster than real time (docs/nodes.md);
                              # the controllers then need use_sim_time: true as well

    # belt_plant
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
    control_rate_hz: 100.0    # Hz, control instants the lockstep plant waits for
    lockstep_duration: 0.0    # s of sim time, 0.0 = run forever

    # belt_mpc and belt_smc
    autostart: true
    state_timeout: 0.05       # s, older state -> safe torque (live)
    reference_alpha: 0.0      # rad (live)
    # preset (live; setting it rewrites every tuning value of that controller):
    #   belt_mpc: paper: model.md 7 exactly (N = 5, Q = diag(100, 100), F = diag(0.1, 0.1),
    #     R = 0.1, |alpha| <= pi and |alpha_dot| <= 5 soft, |du| <= 100, OSQP eps 1e-5);
    #     recommended: Riccati terminal cost, N = 20 (docs/mpc.md);
    #     adaptive: recommended far from the origin, a short near horizon close to it
    #     (time-domain parameter switching, docs/adaptive_mpc.md).
    #   belt_smc: paper: lambda_ = 0.5 1/s, eta = 2 rad/s^2, phi = 0.1 rad/s (model.md 5);
    #     tuned: fastest 2 % settling within |u| <= 5 (docs/smc.md).
    # Any tuning field (belt_mpc: horizon, q_alpha, q_alpha_dot, terminal, f_alpha,
    # f_alpha_dot, r_du, alpha_max, alpha_dot_max, du_max, eps_abs, ...; belt_smc: lambda_,
    # eta, phi, du_max) overrides the preset's value; du_max means different things in the
    # two controllers, so give it per node: -p belt_mpc:du_max:=50.0.
    preset: paper             # paper is a preset of both controllers
    diagnostics_period: 1.0   # s, every node
