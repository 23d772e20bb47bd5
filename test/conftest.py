"""Test-session set-up: DDS stays on loopback and every test process gets its own domain.

This runs before any test module imports rclpy, so every node started by a test -- in this process
or in a subprocess, which inherits the environment -- is confined to loopback and to a domain id no
parallel test run shares.
"""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")


import time

import pytest


@pytest.fixture(scope="session")
def ros_context():
    """One rclpy context for the test process (nodes under test run in their own processes)."""
    import rclpy

    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def probe(ros_context):
    """The test's own node (see ros_harness.Probe), destroyed after the test."""
    from ros_harness import Probe

    p = Probe(f"probe_{time.monotonic_ns()}")
    yield p
    p.close()
