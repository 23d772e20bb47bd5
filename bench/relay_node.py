"""``relay_node``: the estimator's inputs paired and passed on, with no computation at all.

The reference of the node benchmark (:mod:`bench.bench_node`): it subscribes to the same two
tactile streams as ``estimator_node`` (sensor_msgs/JointState on ``tactile/right/contact_angle``
and ``tactile/left/contact_angle``, the estimator's own input QoS), pairs them with the same
:class:`~kinematic_estimator.core.pairing.ApproximateTimePairer` (default queue and slop) and
publishes one trajectory_msgs/JointTrajectory per pair on ``object/configuration`` (the
estimator's output QoS), stamped with the pair's time and carrying the two angles. That is the
least any rclpy node doing this job must do, so its throughput and latency bound what the
estimator can reach on the same machine.

Run: ``python -m bench.relay_node`` (with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` of its own; :mod:`bench.bench_node` starts it so).
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from kinematic_estimator import conversions
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.core.pairing import ApproximateTimePairer, Pair, Side
from kinematic_estimator.interface import CONFIGURATION_TOPIC, INPUT_QOS, JOINT_NAMES, OUTPUT_QOS, TACTILE_TOPICS
from msg_tools.ros_node import run_node

__all__ = ["RelayNode", "main"]

_JOINT_NAMES = list(JOINT_NAMES[:2])  # theta1, theta2


class RelayNode(Node):
    """Pairs the two tactile streams and republishes each pair as one JointTrajectory."""

    def __init__(self) -> None:
        super().__init__("relay_node")
        config = estimator_config(default_values())
        self._pairer: ApproximateTimePairer[float] = ApproximateTimePairer(config.sync_queue_size, config.sync_slop_ns)
        self._frame_id = config.base_frame_id
        self._publisher = self.create_publisher(JointTrajectory, CONFIGURATION_TOPIC, OUTPUT_QOS)
        self._subscriptions_in = [
            self.create_subscription(JointState, topic, lambda msg, side=side: self._on_tactile(side, msg), INPUT_QOS)
            for side, topic in zip((Side.RIGHT, Side.LEFT), TACTILE_TOPICS["angle"], strict=True)
        ]

    def _on_tactile(self, side: Side, msg: JointState) -> None:
        try:
            stamp_ns, angle, _rate = conversions.joint_state_to_angle(msg)
        except conversions.InvalidMessageError:
            return
        pairs, _reason = self._pairer.add(side, stamp_ns, angle)
        for pair in pairs:
            self._publisher.publish(self._message(pair))

    def _message(self, pair: Pair[float]) -> JointTrajectory:
        point = JointTrajectoryPoint(positions=[pair.right, pair.left])
        header = Header(stamp=conversions.ns_to_stamp(pair.stamp_ns), frame_id=self._frame_id)
        return JointTrajectory(header=header, joint_names=_JOINT_NAMES, points=[point])


def main(args: list[str] | None = None) -> int:
    """Spin the relay until interrupted (the global executor, as ``estimator_node`` does)."""
    return run_node(
        RelayNode, "relay_node", "The estimator's inputs paired and relayed (benchmark reference).", args=args
    )


if __name__ == "__main__":
    sys.exit(main())
