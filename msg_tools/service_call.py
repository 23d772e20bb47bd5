"""``msg_tools call SERVICE [VALUES]``: ``ros2 service call`` for installs without ros2cli.

The service's type comes from the ROS graph (or ``--type``), so resuming a paused replay is
``msg_tools call /replay_node/resume``. ``VALUES`` fill the request as ``ros2 service call``'s
YAML does (``"{data: true}"`` for ``std_srvs/srv/SetBool``), read with :func:`yaml.safe_load` and
checked field by field. The response is printed as YAML (``ros2 topic echo`` style). Exit status
0 when the service answered -- 1 when it answered ``success: false`` (std_srvs/Trigger and
friends), did not appear or did not answer within ``--timeout``, or the request was bad.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Mapping
from typing import Any

import yaml

from msg_tools.errors import UnknownMessageTypeError
from msg_tools.live import absolute_topic, private_node
from msg_tools.ros_node import stop_on_signals
from msg_tools.yaml_echo import message_to_yaml

__all__ = ["CALL_NODE_NAME", "ServiceCallError", "call_service", "fill_message", "get_service_class"]

CALL_NODE_NAME = "msg_tools_call"
_POLL_S = 0.1


class ServiceCallError(ValueError):
    """The service cannot be called as asked: not there, no answer, or a bad request."""


def get_service_class(type_name: str) -> type:
    """The rclpy service class of ``pkg/srv/Name`` (or ``pkg/Name``).

    Raises:
        UnknownMessageTypeError: malformed, or not installed here.
    """
    parts = type_name.strip().split("/")
    if len(parts) == 2:
        parts.insert(1, "srv")
    if len(parts) != 3 or parts[1] != "srv" or not all(p.isidentifier() for p in parts):
        raise UnknownMessageTypeError(f"invalid service type {type_name!r}: expected 'package/srv/Name'")
    package, _, name = parts
    try:
        module = importlib.import_module(f"{package}.srv")
    except ImportError:
        raise UnknownMessageTypeError(
            f"service type {type_name!r} is not installed here (no Python module {package}.srv)"
        ) from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, "Request") or not hasattr(cls, "Response"):
        raise UnknownMessageTypeError(f"module {package}.srv has no service type {name!r}")
    return cls


def fill_message(msg: Any, values: Mapping[str, Any], where: str = "request") -> Any:
    """Set the fields of ``msg`` from a mapping (nested mappings for nested messages); returns it.

    Raises:
        ServiceCallError: a name that is no field, or a value of the wrong type.
    """
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise ServiceCallError(f"{where} has no field {name!r} (its fields: {', '.join(fields) or 'none'})")
        current = getattr(msg, name)
        try:
            if isinstance(value, Mapping) and hasattr(current, "get_fields_and_field_types"):
                fill_message(current, value, f"{where}.{name}")
            else:
                setattr(msg, name, value)
        except (AssertionError, TypeError, ValueError) as exc:
            text = " ".join(str(exc).split()) or "wrong type"
            raise ServiceCallError(f"{where}.{name} = {value!r}: {text} (it is {fields[name]})") from None
    return msg


def _parse_values(text: str | None) -> Mapping[str, Any]:
    if not text:
        return {}
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ServiceCallError(f"the request {text!r} is not YAML: {' '.join(str(exc).split())}") from None
    if values is None:
        return {}
    if not isinstance(values, Mapping):
        raise ServiceCallError(f'the request must be a YAML mapping such as "{{data: true}}", got {text!r}')
    return values


def _wait_for_type(node: Any, name: str, timeout_s: float) -> str | None:
    deadline = time.monotonic() + timeout_s
    while True:
        for service, types in node.get_service_names_and_types():
            if service == name and types:
                return types[0]
        if time.monotonic() >= deadline:
            return None
        time.sleep(_POLL_S)


def call_service(service: str, values: str | None = None, type_name: str | None = None, timeout_s: float = 10.0) -> int:
    """Call ``service`` once and print its response; returns the exit status (see the module doc).

    Raises:
        ServiceCallError: the service did not appear or answer in time, or a bad request.
        UnknownMessageTypeError: its type is not installed here.
    """
    name = absolute_topic(service)
    request_values = _parse_values(values)
    with stop_on_signals() as stop, private_node(CALL_NODE_NAME) as (node, executor):
        found = type_name or _wait_for_type(node, name, timeout_s)
        if found is None:
            raise ServiceCallError(
                f"service {name} did not appear within {timeout_s:g} s (is its node running on this ROS_DOMAIN_ID?)"
            )
        srv = get_service_class(found)
        request = fill_message(srv.Request(), request_values)
        client = node.create_client(srv, name)
        deadline = time.monotonic() + timeout_s
        while not client.service_is_ready() and time.monotonic() < deadline and not stop.is_set():
            executor.spin_once(timeout_sec=_POLL_S)
        future = client.call_async(request)
        while not future.done() and time.monotonic() < deadline and not stop.is_set():
            executor.spin_once(timeout_sec=_POLL_S)
        if stop.is_set():
            return 130
        if not future.done():
            raise ServiceCallError(f"service {name} ({found}) did not answer within {timeout_s:g} s")
        response = future.result()
    print(message_to_yaml(response) + "---", flush=True)
    return 1 if getattr(response, "success", True) is False else 0
