# The wrist_belt physical set (docs/model.md 6.2): coefficients computed from pulley and belt
# data (model.md section 2). Load after paper.yaml; overrides only what differs (alone, the
# nodes' defaults fill in the rest: launch/belt_wrist.launch.py loads it that way).
# Values under /** (docs/nodes.md, "Parameter precedence"): -p and launch arguments win.
# Damping convention: physical (d = +1).
/**:
  ros__parameters:
    plant_set: wrist_belt
    damping: physical         # physical (d = +1) | as_printed (d = -1)
    u_max: 5.0                # N*m
    physical:
      r1: 0.1                 # m, drive pulley radius
      r2: 0.2                 # m, driven pulley radius
      J1: 0.01                # kg*m^2
      J2: 0.2                 # kg*m^2
      EA: 100000.0            # N, belt axial stiffness
      a: 0.3                  # m, centre distance
      k_quad: 10.0            # 1/m
      k_cubic: 2000.0         # 1/m^2
      c: 0.8333333333333334   # N*s/m (mu = c*S = 1 1/s)
