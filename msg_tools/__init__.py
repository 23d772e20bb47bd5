"""msg_tools: generic rosbag2/MCAP and message tools for rclpy, without ros2cli or rosbag2_py.

Generic: nothing here imports ``kinematic_estimator`` (a test parses every import to hold it so);
the estimator uses these tools and adds its own ``msg_tools`` subcommands through entry points.

* :mod:`msg_tools.bag` -- :class:`BagReader`, :class:`BagWriter`, :func:`bag_info`,
  :func:`format_info`.
* :mod:`msg_tools.typesupport` -- type names, message classes, ``ros2msg`` definitions, exact CDR.
* :mod:`msg_tools.yaml_echo` -- :func:`message_to_yaml`, :func:`message_to_csv_row`,
  :func:`get_field`; :mod:`msg_tools.echo` prints a bag like ``ros2 topic echo``.
* :mod:`msg_tools.live` -- ``record`` and ``echo`` of live topics.
* :mod:`msg_tools.replay_node` -- ``replay_node``: a bag played on its recorded topics and timing.
* :mod:`msg_tools.ros_node` -- one ``main()`` for nodes (:func:`~msg_tools.ros_node.run_node`),
  parameter descriptors, rcl errors on one line; :mod:`msg_tools.transport` (sequence gaps),
  :mod:`msg_tools.stamps` (Time <-> ns), :mod:`msg_tools.processes` (child processes),
  :mod:`msg_tools.ament` (share directories).
* :mod:`msg_tools.cli` -- the ``msg_tools`` command; :mod:`msg_tools.verb` -- its extension point.
* :mod:`msg_tools.errors` -- :class:`BagError` and its subclasses, errors on one line.
"""

from msg_tools.bag import (
    METADATA_VERSION,
    BagInfo,
    BagReader,
    BagWriter,
    RawMessage,
    TopicInfo,
    bag_info,
    format_info,
)
from msg_tools.errors import (
    BagCorruptError,
    BagError,
    BagExistsError,
    BagMetadataError,
    BagNotFoundError,
    BagWarning,
    FieldPathError,
    MessageDecodeError,
    UnknownMessageTypeError,
)
from msg_tools.typesupport import get_message_class, message_definition, normalize_type_name, type_name_of
from msg_tools.yaml_echo import get_field, message_to_csv_row, message_to_yaml

__all__ = [
    "METADATA_VERSION",
    "BagCorruptError",
    "BagError",
    "BagExistsError",
    "BagInfo",
    "BagMetadataError",
    "BagNotFoundError",
    "BagReader",
    "BagWarning",
    "BagWriter",
    "FieldPathError",
    "MessageDecodeError",
    "RawMessage",
    "TopicInfo",
    "UnknownMessageTypeError",
    "bag_info",
    "format_info",
    "get_field",
    "get_message_class",
    "message_definition",
    "message_to_csv_row",
    "message_to_yaml",
    "normalize_type_name",
    "type_name_of",
]
