"""belt_mpc: the MPC (belt_core.mpc.MpcController on DAQP or OSQP) as a lifecycle node.

All behaviour lives in ``belt_ros.controller_node.ControllerNode``; this module only names the
controller, its default rate (100 Hz: model.md Ts = 10 ms) and describes its parameters.
"""

import sys

from belt_core import topics
from belt_core.mpc_params import SOLVERS
from belt_core.native import STEP_IMPLS
from belt_ros.controller_node import ControllerNode
from belt_ros.controller_node import run

# field -> (description with unit, low, high) or (description, allowed strings); defaults come
# from belt_core.mpc presets.
MPC_TUNING = {
    'horizon': ('Prediction horizon N, samples (rebuilds the QP).', 1, 1000),
    'q_alpha': ('Stage weight on alpha - alpha_ref, 1/rad^2.', 0.0, None),
    'q_alpha_dot': ('Stage weight on alpha_dot, s^2/rad^2.', 0.0, None),
    'terminal': ('Terminal cost: weights (f_alpha, f_alpha_dot) or riccati (DARE).',),
    'f_alpha': ('Terminal weight on alpha (terminal=weights), 1/rad^2.', 0.0, None),
    'f_alpha_dot': ('Terminal weight on alpha_dot (terminal=weights), s^2/rad^2.', 0.0, None),
    'r_du': ('Weight on each delta-u, 1/(N*m)^2.', 0.0, None),
    'alpha_max': ('Soft bound |alpha| <= alpha_max, rad.', 0.0, None),
    'alpha_dot_max': ('Soft bound |alpha_dot| <= alpha_dot_max, rad/s.', 0.0, None),
    'du_max': ('Hard bound on |delta-u| per sample, N*m.', 0.0, None),
    'soft_penalty': ('Penalty rho on the soft-constraint slacks.', 0.0, None),
    'discretization': ('Discretisation of the prediction model: zoh or euler.',),
    'linearization': ('Linearise about the current state (paper) or along the shifted plan '
                      '(trajectory).',),
    'solver': ('QP backend: daqp (condensed QP, dual active set, exact) or osqp (sparse QP, '
               'ADMM, accurate to eps_abs/eps_rel); rebuilds the QP.', SOLVERS),
    'step_impl': ('The DAQP step: compiled (C, belt_native; the reference runs, with a '
                  'logged reason, where it is not built) or reference (numpy); rebuilds the '
                  'QP.', STEP_IMPLS),
    'eps_abs': ('OSQP absolute tolerance.', 0.0, None),
    'eps_rel': ('OSQP relative tolerance.', 0.0, None),
    'max_iter': ('Iteration limit of the QP solver.', 1, 1000000000),
    'time_limit': ('Time limit per solve, s (0.0: none; <= ts); a later answer is a failed '
                   'solve.', 0.0, None),
    'polishing': ('OSQP solution polishing.',),
    'warm_start': ('Warm start from the previous solution (OSQP) or working set (DAQP).',),
    'schedule': ('Horizon schedule: fixed, or adaptive (far: horizon, near: near_horizon; '
                 'docs/adaptive_mpc.md).',),
    'near_horizon': ('Horizon of the near entry of the adaptive schedule, samples.', 1, 1000),
    'near_r_du_scale': ('Factor on r_du in the near entry of the adaptive schedule.', 0.0, None),
    'switch_enter': ('Adaptive: switch to near below this fraction of the admissible radius.',
                     0.0, 10.0),
    'switch_exit': ('Adaptive: switch back to far above this fraction of the admissible '
                    'radius.', 0.0, 10.0),
}


class MpcNode(ControllerNode):
    """belt_mpc."""

    kind = 'mpc'
    node_name = topics.MPC_NODE
    default_rate_hz = 100.0
    default_preset = 'paper'
    tuning_table = MPC_TUNING


def main(args=None):
    return run(MpcNode, args)


if __name__ == '__main__':
    sys.exit(main())
