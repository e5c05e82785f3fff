"""belt_smc: the sliding-mode controller (belt_core.smc.SmcController) as a lifecycle node.

All behaviour lives in ``belt_ros.controller_node.ControllerNode``; this module only names the
controller, its default rate (100 Hz, the same Ts = 10 ms as the MPC) and describes its
parameters.
"""

import sys

from belt_core import topics
from belt_ros.controller_node import ControllerNode
from belt_ros.controller_node import run

# field -> (description with unit, low, high[, ROS value meaning None]).
SMC_TUNING = {
    'lambda_': ('Sliding-surface slope lambda, 1/s.', 0.0, None),
    'eta': ('Reaching rate eta of |s| outside the boundary layer, rad/s^2.', 0.0, None),
    'phi': ('Boundary-layer half width phi (sat(s/phi)), rad/s.', 0.0, None),
    'du_max': ('Rate limit per sample, N*m (0.0: no limit).', 0.0, None, 0.0),
}


class SmcNode(ControllerNode):
    """belt_smc."""

    kind = 'smc'
    node_name = topics.SMC_NODE
    default_rate_hz = 100.0
    default_preset = 'paper'
    tuning_table = SMC_TUNING


def main(args=None):
    return run(SmcNode, args)


if __name__ == '__main__':
    sys.exit(main())
