"""Exceptions and warnings of :mod:`msg_tools`.

Every error the library raises on purpose derives from :class:`BagError`, so a caller can catch
one class and never see a raw ``struct``/``mcap``/``yaml`` exception escape from a damaged bag.

Hierarchy::

    BagError
    ├── BagNotFoundError          the path holds no bag
    ├── BagExistsError            the writer's target exists and overwrite was not allowed
    ├── BagCorruptError           a data file is empty, truncated or damaged
    ├── BagMetadataError          metadata.yaml missing where needed, invalid, or contradicted
    ├── UnknownMessageTypeError   a type name cannot be resolved, imported or found on disk
    ├── MessageDecodeError        bytes do not deserialise as the topic's type
    └── FieldPathError            a field path (``a.b.c``) does not name a field of a message

    BagWarning (UserWarning)      something is off but every message is still readable
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "BagCorruptError",
    "BagError",
    "BagExistsError",
    "BagMetadataError",
    "BagNotFoundError",
    "BagWarning",
    "FieldPathError",
    "MessageDecodeError",
    "UnknownMessageTypeError",
]


class BagError(Exception):
    """Root of every error raised by :mod:`msg_tools`."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The path does not exist, or holds neither ``metadata.yaml`` nor any ``.mcap`` file."""


class BagExistsError(BagError, FileExistsError):
    """The output path of a writer exists and ``overwrite`` was not given."""


class BagCorruptError(BagError):
    """A data file is empty, truncated or otherwise damaged.

    Attributes:
        path: the damaged file.
        intact_messages: how many intact messages were read from that file before the damage,
            or ``None`` when the damage was found before any message was read (for example a bad
            header at open).
    """

    def __init__(self, path: Path | str, reason: str, intact_messages: int | None = None) -> None:
        self.path = Path(path)
        self.reason = reason
        self.intact_messages = intact_messages
        text = f"{self.path}: {reason}"
        if intact_messages is not None:
            text += f" (after {intact_messages} intact message{'s' if intact_messages != 1 else ''})"
        super().__init__(text)


class BagMetadataError(BagError):
    """``metadata.yaml`` is invalid, unsupported, or disagrees with the data files."""


class UnknownMessageTypeError(BagError):
    """A message type name cannot be resolved to a Python class or a ``.msg`` definition."""


class MessageDecodeError(BagError):
    """Serialised bytes could not be deserialised as the message type of their topic."""


class FieldPathError(BagError, ValueError):
    """A dotted field path does not name a field of the message it is applied to."""


class BagWarning(UserWarning):
    """A non-fatal problem: metadata disagrees with the data, or an index had to be rebuilt."""
