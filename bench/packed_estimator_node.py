"""What-if for the node benchmark: ``estimator_node`` publishing pre-serialised outputs.

The same node (a subclass, nothing else changed) except that each estimate's messages are packed
into CDR bytes by :class:`kinematic_estimator.offline.output_encoder.OutputEncoder` (the bytes ``msg_tools estimate``
writes, checked against the message path) and published raw (``Publisher.publish(bytes)``),
instead of being built as rclpy message objects and converted by rclpy. It measures what moving
that encoder into ``conversions`` and using it in the node would buy; it relies on the node's
private attributes, so it is a benchmark tool only: ``python -m bench.bench_node --what-if``.
"""

from __future__ import annotations

import sys

from kinematic_estimator import conversions
from kinematic_estimator.core.config import ParameterFileError
from kinematic_estimator.core.pipeline import ObjectEstimate
from kinematic_estimator.estimator_node import EstimatorNode, StartupError
from kinematic_estimator.offline.output_encoder import OutputEncoder
from msg_tools.ros_node import run_node

__all__ = ["PackedEstimatorNode", "main"]


class PackedEstimatorNode(EstimatorNode):
    """estimator_node whose outputs are packed by OutputEncoder and published as bytes."""

    def _make_message_builder(self) -> conversions.EstimateMessages:
        values = self._values
        self._encoder = OutputEncoder(
            values["base_frame_id"], self._pipeline.config.geometry, values["publish_markers"]
        )
        return super()._make_message_builder()

    def _publish_estimate(self, estimate: ObjectEstimate) -> None:
        for topic, data in self._encoder.encode(estimate):
            self._publishers_out[topic].publish(data)
        self._published += 1
        self._positions_only += estimate.sample.warming_up


def main(args: list[str] | None = None) -> int:
    """Spin the node until interrupted."""
    return run_node(
        PackedEstimatorNode,
        "packed_estimator_node",
        "estimator_node publishing pre-serialised outputs (benchmark what-if).",
        args=args,
        startup_errors=(StartupError, ParameterFileError),
    )


if __name__ == "__main__":
    sys.exit(main())
