"""The reference reader of part 2: rosbags (pinned in requirements-test.txt) reads and deserialises a bag.

Run as a whole process, as a user would time it: ``python -m bench.rosbags_read BAG`` opens the bag
with :class:`rosbags.rosbag2.Reader`, deserialises every message with the Jazzy type store
(``deserialize_cdr``) and prints the number of messages. It imports nothing of this repository, so
its time is rosbags' alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["main", "read_all"]


def read_all(path: Path) -> int:
    """Every message of the bag at ``path``, deserialised; returns how many."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    count = 0
    with Reader(path) as reader:
        for connection, _timestamp, data in reader.messages():
            typestore.deserialize_cdr(data, connection.msgtype)
            count += 1
    return count


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    print(read_all(Path(args[0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
