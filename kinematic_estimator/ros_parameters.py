"""What both nodes need to declare parameters and report rcl's errors (rclpy only, no node)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

__all__ = ["descriptor", "rcl_error_text"]


def descriptor(
    description: str,
    default: Any,
    low: float | None = None,
    high: float | None = None,
    choices: Sequence[str] = (),
    length: int | None = None,
    read_only: bool = False,
) -> ParameterDescriptor:
    """A ParameterDescriptor with description and range (ROS applies ranges to scalar numbers only;
    a list's bounds and a string's choices go into ``additional_constraints``)."""
    result = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        result.additional_constraints = f"one of: {', '.join(choices)}"
    if low is None or isinstance(default, bool):
        return result
    if isinstance(default, float):
        result.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    elif isinstance(default, int):
        result.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    elif isinstance(default, list):
        result.additional_constraints = f"{length} numbers, each in [{low}, {high}]"
    return result


def rcl_error_text(exc: Exception) -> str:
    """An rcl error on one line, without the C source locations rcl appends (", at file.c:123")."""
    return re.sub(r", at \S+:\d+", "", " ".join(str(exc).split()))
