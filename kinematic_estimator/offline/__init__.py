"""The estimator's offline tools: what runs on recorded or synthesised data, without a live node.

* :mod:`.synth` -- the paper's scenario as a bag, with exact ground truth (``msg_tools synth``);
* :mod:`.estimate` -- the node's pipeline over a bag (``msg_tools estimate``), its outputs
  serialised by :mod:`kinematic_estimator.output_encoder` as the node's are;
* :mod:`.evaluate` -- estimates against ground truth (``msg_tools evaluate``);
* :mod:`.plot` -- the paper's Fig. 4 from a bag (``msg_tools plot``; the only user of matplotlib);
* :mod:`.verbs` -- those four as ``msg_tools`` subcommands (entry points, see :mod:`msg_tools.verb`);
* :mod:`.demo` -- the main job, ``scripts/demo``, with :mod:`.resume_replay`.
"""

__all__: list[str] = []
