"""kinematic_estimator: two-link object kinematics from tactile contact angles.

Layers (imports only point downwards):

* :mod:`kinematic_estimator.core` -- pure numpy: the paper's kinematics (eqs. 7, 11-19),
  differentiation of measured angles, stream pairing, validity, the estimation pipeline.
* :mod:`kinematic_estimator.conversions` -- ROS messages <-> core arrays (no node).
* :mod:`msg_tools` -- rosbag2/MCAP IO, synthetic data, offline estimation, evaluation, plots.
* the nodes (:mod:`kinematic_estimator.estimator_node`, :mod:`kinematic_estimator.replay_node`).
"""

__all__: list[str] = []
