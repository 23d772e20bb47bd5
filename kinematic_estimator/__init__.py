"""kinematic_estimator: two-link object kinematics from tactile contact angles.

Layers (imports only point downwards; ``docs/architecture.md``):

* :mod:`kinematic_estimator.core` -- pure numpy: the paper's kinematics (eqs. 7, 11-19),
  differentiation of measured angles, stream pairing, configuration, the estimation pipeline.
* :mod:`kinematic_estimator.interface` -- the ROS interface, written once: topic and joint names,
  QoS profiles, shared constants.
* :mod:`kinematic_estimator.conversions` -- ROS messages <-> core arrays (no node);
  :mod:`kinematic_estimator.diagnostics` -- diagnostic_updater's conventions by hand.
* the node, :mod:`kinematic_estimator.estimator_node`, and the offline tools,
  :mod:`kinematic_estimator.offline` (synth, estimate, evaluate, plot, the demo).

Generic bag and message tools, and the replay node, are :mod:`msg_tools`: the estimator uses
them, they never import the estimator.
"""

__all__: list[str] = []
