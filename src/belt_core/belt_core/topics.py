"""Topic, service and node names of the beltdrive graph: the one place they are spelled.

Names are relative (no leading slash) so a namespace or a remap moves the whole graph; with the
default (root) namespace they resolve to /belt/joint_state etc. Message types are standard ones
(so rosbag2, Foxglove and mcap read them unchanged).
"""

from belt_core import kinds

PLANT_NODE = 'belt_plant'
RECORD_NODE = 'belt_record'
REPLAY_NODE = 'belt_replay'

# The command sources and their node names come from the one registry (belt_core.kinds).
CONTROLLERS = kinds.FEEDBACK  # the feedback controllers (nodes belt_mpc, belt_smc)
COMMAND_SOURCES = kinds.ALL  # names usable as the plant's active_controller
EXCITATION = 'excite'  # the designed identification input (node belt_excitation, docs/identify.md)
OPEN_LOOP = 'none'
MPC_NODE = kinds.node_of('mpc')
SMC_NODE = kinds.node_of('smc')
EXCITE_NODE = kinds.node_of(EXCITATION)  # = its executable's (belt_excite is the experiment)

JOINT_STATE = 'belt/joint_state'  # sensor_msgs/msg/JointState: alpha, alpha_dot, applied torque
JOINT_NAME = 'belt_torsion'  # JointState.name[0]
DIAGNOSTICS = '/diagnostics'  # diagnostic_msgs/msg/DiagnosticArray (absolute by convention)
CLOCK = '/clock'  # rosgraph_msgs/msg/Clock when the plant publishes sim time


def torque_cmd(controller):
    """Command topic of a controller: geometry_msgs/msg/WrenchStamped, torque.z = u (N*m).

    The stamp is that of the state sample the command was computed from.
    """
    return f'belt/{controller}/torque_cmd'


def controller_status(controller):
    """Per-step status of a controller (std_msgs/msg/String, JSON: status, source, timing)."""
    return f'belt/{controller}/status'


RESET_SERVICE = 'belt_plant/reset'  # std_srvs/srv/Trigger: back to the configured initial state
