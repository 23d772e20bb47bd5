"""What every node here needs around it: the Jazzy ``main()``, parameter descriptors, rcl's errors.

:func:`run_node` is the ``main()`` of ros2/examples and ros2/demos (``rclpy.init``, spin,
``KeyboardInterrupt`` / ``ExternalShutdownException``, destroy, ``try_shutdown``), once, with what
a user needs on top: ``--help`` answered before rclpy starts, and a node that cannot start -- a
parameter file rcl's parser refuses, a parameter out of range or of the wrong type -- ends with
one line on stderr and exit status 2, never a traceback. :func:`descriptor` builds the
``ParameterDescriptor`` of a declared parameter; :func:`rcl_error_text` puts an rcl error on one
line.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import rclpy
import rclpy.exceptions
import rclpy.utilities
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ["PARAMETER_ERRORS", "descriptor", "rcl_error_text", "run_node", "stop_on_signals"]

#: What ``declare_parameter`` raises for an override of the wrong type or out of its range.
PARAMETER_ERRORS: tuple[type[Exception], ...] = (
    rclpy.exceptions.InvalidParameterValueException,
    rclpy.exceptions.InvalidParameterTypeException,  # e.g. topics:=/a instead of topics:=[/a]
)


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


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM for the duration of the block (handlers restored after).

    For a program that must finish its work when told to stop (close a bag, publish its last
    outputs): rclpy's own handlers would shut its context down at once. Start rclpy without them
    (``run_node(..., signals=False)``, or ``rclpy.init(signal_handler_options=NO)``) and poll the
    event between ``spin_once`` calls. Outside the main thread the event is never set.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda _signum, _frame: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _spin(node: Node) -> int:
    rclpy.spin(node)
    return 0


def run_node(
    make_node: Callable[[], Node],
    name: str,
    description: str,
    *,
    epilog: str = "",
    args: Sequence[str] | None = None,
    startup_errors: tuple[type[BaseException], ...] = (ValueError,),
    refusal: str = "refusing to start: ",
    run: Callable[[Any], int] = _spin,
    run_errors: Mapping[type[BaseException], tuple[str, int]] | None = None,
    signals: bool = True,
) -> int:
    """The ``main()`` of a node: returns its exit status.

    Args:
        make_node: creates the node (after ``rclpy.init``); ``startup_errors`` it raises, and
            :data:`PARAMETER_ERRORS`, end the process with status 2 and one line
            ``<name>: <refusal><error>`` on stderr, as does a command line rcl refuses.
        name: the executable's name, for ``--help`` and the error lines.
        description, epilog: the ``--help`` text (the arguments before ``--ros-args``).
        args: the command line, ``sys.argv`` by default (ROS arguments go to rclpy untouched).
        run: what to do with the node, returning the exit status; default :func:`rclpy.spin`
            (status 0). Ctrl-C and an external shutdown end it with status 0.
        run_errors: errors of ``run`` that end the process with one line ``<name>: <prefix><error>``
            and the given status, e.g. ``{BagError: ("cannot replay: ", 1)}``.
        signals: False starts rclpy without its SIGINT/SIGTERM handlers (which shut the context
            down at once): ``run`` then stops on :func:`stop_on_signals` and can finish its work.
    """
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog=name, description=description, epilog=epilog or None)
    try:
        parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])  # --help; anything else is a usage error
        if signals:
            rclpy.init(args=argv)
        else:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as exc:  # e.g. a parameter file rcl's YAML parser refuses
        print(f"{name}: {refusal}{rcl_error_text(exc)}", file=sys.stderr)
        return 2
    node = None
    handled = tuple((run_errors or {}).items())
    try:
        try:
            node = make_node()
        except (*startup_errors, *PARAMETER_ERRORS) as exc:
            print(f"{name}: {refusal}{exc}", file=sys.stderr)
            return 2
        return run(node)
    except tuple(kind for kind, _ in handled) as exc:
        prefix, status = next(value for kind, value in handled if isinstance(exc, kind))
        print(f"{name}: {prefix}{exc}", file=sys.stderr)
        return status
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
