"""Pure numpy core: no ROS import anywhere below this package."""
