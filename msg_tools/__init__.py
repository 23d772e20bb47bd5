"""msg_tools: rosbag2/MCAP bag IO and ``ros2 topic echo`` style printing for rclpy messages.

* :mod:`msg_tools.bag` -- :class:`BagReader`, :class:`BagWriter`, :func:`bag_info`,
  :func:`format_info`.
* :mod:`msg_tools.typesupport` -- type names, message classes, ``ros2msg`` definitions.
* :mod:`msg_tools.yaml_echo` -- :func:`message_to_yaml`, :func:`message_to_csv_row`,
  :func:`get_field`.
* :mod:`msg_tools.errors` -- :class:`BagError` and its subclasses.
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
