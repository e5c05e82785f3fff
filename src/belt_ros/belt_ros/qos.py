"""QoS profiles of the beltdrive graph: the one place they are chosen (style.md section 3).

- State and command: RELIABLE, VOLATILE, KEEP_LAST depth 1. Only the newest sample matters; a
  reliable publisher serves reliable and best-effort subscribers alike.
- Status (per control step, for logging/bags): RELIABLE, KEEP_LAST depth 10.
- Latched config for late joiners: TRANSIENT_LOCAL depth 1 (nav2 ``amcl_pose`` style).
- /clock: RELIABLE depth 1 on the publisher; rclpy's TimeSource subscribes best effort.

No ``deadline`` policy is set: a subscription asking for a finite deadline does not match a
publisher that offers none (e.g. a third-party tool), so the plant's watchdog checks the age of
the command stamp on every tick instead (it also works on sim time and in lockstep).

Publishers take ``publisher_options()`` so a YAML file can override history/depth/reliability
(``qos_overrides./belt/joint_state.publisher.reliability: best_effort``).
"""

from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions


def _reliable(depth):
    """RELIABLE, VOLATILE, KEEP_LAST ``depth``: a reliable publisher serves every reader."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


STATE_QOS = _reliable(1)
"""sensor_msgs/JointState of the plant: only the newest sample matters."""

COMMAND_QOS = _reliable(1)
"""geometry_msgs/WrenchStamped torque commands: only the newest command matters."""

STATUS_QOS = _reliable(10)
"""std_msgs/String per-step controller status."""

CLOCK_QOS = _reliable(1)
"""rosgraph_msgs/Clock published by the plant."""

DIAGNOSTICS_QOS = _reliable(10)
"""diagnostic_msgs/DiagnosticArray on /diagnostics."""


def publisher_options():
    """QoS overriding options for a publisher: history, depth, reliability from parameters."""
    return QoSOverridingOptions.with_default_policies()


def copy_of(profile):
    """A fresh copy of ``profile`` (QoS overrides mutate the profile they are given)."""
    return QoSProfile(history=profile.history, depth=profile.depth,
                      reliability=profile.reliability, durability=profile.durability,
                      deadline=profile.deadline, lifespan=profile.lifespan,
                      liveliness=profile.liveliness,
                      liveliness_lease_duration=profile.liveliness_lease_duration)
