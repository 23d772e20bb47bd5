"""Test-session set-up: DDS stays on loopback and every test process gets its own domain.

This runs before any test module imports rclpy, so every node started by a test -- in this process
or in a subprocess, which inherits the environment -- is confined to loopback and to a domain id no
parallel test run shares.
"""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
