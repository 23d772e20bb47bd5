"""What-if for the node benchmark: a node spun by rclpy's experimental EventsExecutor.

``python -m bench.events_node MODULE:CLASS [--ros-args ...]`` creates ``CLASS()`` from ``MODULE``
(e.g. ``kinematic_estimator.estimator_node:EstimatorNode``) and spins it with
``rclpy.experimental.events_executor.EventsExecutor`` instead of the default
``SingleThreadedExecutor`` that ``rclpy.spin`` uses. The default executor rebuilds its wait set
in Python on every wake-up, which at these rates costs more CPU per message than the node's own
work; this measures what switching executors would buy. A benchmark tool only
(``python -m bench.bench_node --what-if``).
"""

from __future__ import annotations

import importlib
import sys

import rclpy
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from msg_tools.ros_node import run_node

__all__ = ["main"]


def _spin_events(node: Node) -> int:
    executor = EventsExecutor()
    executor.add_node(node)
    while rclpy.ok():  # spin_once: this rclpy's EventsExecutor.spin() takes no events here
        executor.spin_once(timeout_sec=0.1)
    return 0


def main(args: list[str] | None = None) -> int:
    """Spin ``MODULE:CLASS`` (the first non-ROS argument) with the events executor until interrupted."""
    argv = sys.argv if args is None else args
    target = remove_ros_args(argv)[1:]
    if len(target) != 1 or ":" not in target[0]:
        print("usage: python -m bench.events_node MODULE:CLASS [--ros-args ...]", file=sys.stderr)
        return 2
    module, name = target[0].split(":", 1)
    node_class = getattr(importlib.import_module(module), name)
    ros_only = [arg for arg in argv if arg != target[0]]  # run_node's --help parser takes no other argument
    return run_node(node_class, "events_node", __doc__.splitlines()[0], args=ros_only, run=_spin_events)


if __name__ == "__main__":
    sys.exit(main())
