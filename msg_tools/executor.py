"""An rclpy executor that takes every queued message on each wake, from a wait set it builds once.

Why: rclpy's :class:`~rclpy.executors.SingleThreadedExecutor` rebuilds its wait set in Python on
every wake -- each subscription, timer, client, service, guard condition and QoS-event waitable of
every node (a node's parameter services alone are six) -- and runs each callback as a Task, one
message per subscription per wake. For a node fed at 1 kHz that is most of its CPU time
(``python -m bench.bench_node``: a textbook relay node spends several times the CPU per message of
the same work here).

:class:`DrainingExecutor` is a SingleThreadedExecutor that

* keeps the entity lists of its nodes until something changes (:meth:`wake`: a node added or
  removed, an entity created or destroyed, a task created) and only refills the wait set on a wake;
* takes **every** queued message of each ready subscription on a wake and calls its callback for
  each, as the base class would (message only, or message and message info; raw bytes for a raw
  subscription), without a Task per message;
* calls one *drain* function for a group of subscriptions registered with :meth:`add_drain`
  instead: it takes their messages itself (e.g. to merge two streams by stamp before using them);
* serves timers, services, clients, guard conditions, QoS events, tasks and coroutine callbacks
  through the base class's own machinery (:meth:`~rclpy.executors.Executor.wait_for_ready_callbacks`),
  exactly as SingleThreadedExecutor does; they are rare next to messages.

Single-threaded, like the class it extends: call ``spin`` / ``spin_once`` from one thread.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor, TimeoutException
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription

__all__ = ["DrainingExecutor"]

Drain = Callable[[], None]


class _Plan:
    """One wait's worth of entities, gathered from the nodes once; the wait set sized for them."""

    def __init__(
        self, nodes: list[Node], drains: dict[Subscription, Drain], own_guards: list[GuardCondition], context: Context
    ) -> None:
        self.subscriptions = [s for n in nodes for s in n.subscriptions]
        self.timers = [t for n in nodes for t in n.timers]
        self.clients = [c for n in nodes for c in n.clients]
        self.services = [s for n in nodes for s in n.services]
        self.guards = [g for n in nodes for g in n.guards]
        self.waitables = [w for n in nodes for w in n.waitables]
        counts = [len(self.subscriptions), len(self.guards) + len(own_guards), len(self.timers)]
        counts += [len(self.clients), len(self.services), 0]
        for waitable in self.waitables:
            extra = waitable.get_num_entities()
            counts[0] += extra.num_subscriptions
            counts[1] += extra.num_guard_conditions
            counts[2] += extra.num_timers
            counts[3] += extra.num_clients
            counts[4] += extra.num_services
            counts[5] += extra.num_events
        self.wait_set = _rclpy.WaitSet(*counts, context.handle)
        self.handles = [
            e.handle
            for e in (*self.subscriptions, *self.guards, *own_guards, *self.timers, *self.clients, *self.services)
        ]
        self.add = (
            [self.wait_set.add_subscription] * len(self.subscriptions)
            + [self.wait_set.add_guard_condition] * (len(self.guards) + len(own_guards))
            + [self.wait_set.add_timer] * len(self.timers)
            + [self.wait_set.add_client] * len(self.clients)
            + [self.wait_set.add_service] * len(self.services)
        )
        self.context_handle = context.handle
        # Per subscription pointer: a drain (called once per wake for its group), a (subscription,
        # wants message info) to take until empty here, or None (served by the base class).
        self.by_pointer: dict[int, Drain | tuple[Subscription, bool] | None] = {}
        for sub in self.subscriptions:
            if sub in drains:
                self.by_pointer[sub.handle.pointer] = drains[sub]
            elif inspect.iscoroutinefunction(sub.callback):
                self.by_pointer[sub.handle.pointer] = None
            else:
                self.by_pointer[sub.handle.pointer] = (sub, _wants_info(sub.callback))
        self.guard_pointers = {g.handle.pointer: g for g in self.guards}
        self.changed_pointer = own_guards[0].handle.pointer


class DrainingExecutor(SingleThreadedExecutor):
    """A SingleThreadedExecutor that waits on a wait set built once and takes subscriptions until empty."""

    def __init__(self, *, context: Context | None = None) -> None:
        super().__init__(context=context)
        self._drains: dict[Subscription, Drain] = {}
        self._changed = GuardCondition(None, None, context=self.context)
        self._sigint = SignalHandlerGuardCondition(self.context)
        self._plan: _Plan | None = None
        self._stopped = False

    def add_drain(self, subscriptions: Iterable[Subscription], drain: Drain) -> None:
        """On a wake where any of ``subscriptions`` has messages, call ``drain()`` once (not their callbacks).

        ``drain`` takes the messages itself (``subscription.handle.take_message(msg_type, raw)``
        until it returns None); whatever it leaves wakes the executor again.
        """
        for subscription in subscriptions:
            self._drains[subscription] = drain
        self.wake()

    # -- changes ---------------------------------------------------------------------------
    def wake(self) -> None:
        """Something changed (entities, nodes, tasks): rebuild the plan before the next wait."""
        self._plan = None
        if self._changed is not None:
            self._changed.trigger()
        super().wake()

    def add_node(self, node: Node) -> bool:
        added = super().add_node(node)
        self.wake()
        return added

    def remove_node(self, node: Node) -> None:
        super().remove_node(node)
        gone = set(node.subscriptions)
        self._drains = {s: d for s, d in self._drains.items() if s not in gone}
        self.wake()

    def create_task(self, callback: Any, *args: Any, **kwargs: Any) -> Any:
        task = super().create_task(callback, *args, **kwargs)
        self.wake()
        return task

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        self._stopped = True
        self.wake()
        done = super().shutdown(timeout_sec)
        for guard in (self._changed, self._sigint):
            if guard is not None:
                guard.destroy()
        self._changed = self._sigint = None
        self._plan = None
        return done

    # -- spinning --------------------------------------------------------------------------
    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait (at most ``timeout_sec``; None: until something happens) and serve everything ready."""
        if self._stopped:
            return
        plan = self._plan
        if plan is None:
            plan = self._plan = _Plan(self.get_nodes(), self._drains, [self._changed, self._sigint], self.context)
        wait_set = plan.wait_set
        timeout_ns = -1 if timeout_sec is None or timeout_sec < 0 else int(timeout_sec * 1e9)
        entered: list[Any] = []
        try:
            for handle in plan.handles:
                handle.__enter__()
                entered.append(handle)
            for waitable in plan.waitables:
                waitable.__enter__()
                entered.append(waitable)
            plan.context_handle.__enter__()
            entered.append(plan.context_handle)
            wait_set.clear_entities()
            for add, handle in zip(plan.add, plan.handles, strict=True):
                add(handle)
            for waitable in plan.waitables:
                waitable.add_to_wait_set(wait_set)
            wait_set.wait(timeout_ns)
            if self._stopped:
                return
            if not self.context.ok():
                raise ExternalShutdownException()
            ready_subscriptions = wait_set.get_ready_entities("subscription")
            delegate = bool(
                wait_set.get_ready_entities("timer")
                or wait_set.get_ready_entities("client")
                or wait_set.get_ready_entities("service")
            )
            for pointer in wait_set.get_ready_entities("guard_condition"):
                guard = plan.guard_pointers.get(pointer)
                if guard is not None:  # a node's guard: the base class must see it triggered
                    guard.trigger()
                    delegate = True
                elif pointer == plan.changed_pointer:
                    delegate = True  # a task may be waiting for the base class
            if not delegate:
                delegate = any(w.is_ready(wait_set) for w in plan.waitables)
        finally:
            for item in reversed(entered):
                item.__exit__(None, None, None)
        drained: set[Drain] = set()
        for pointer in ready_subscriptions:
            target = plan.by_pointer.get(pointer, None)
            if target is None:
                delegate = True
            elif isinstance(target, tuple):
                _take_all(*target)
            elif target not in drained:
                drained.add(target)
                target()
            if self._plan is not plan:  # a callback created or destroyed something: what is left wakes us again
                return
        if delegate:
            self._serve_the_rest()

    def _serve_the_rest(self) -> None:
        """Everything the base class serves that is ready now (one pass of its own wait set)."""
        while True:
            try:
                handler, _entity, _node = self.wait_for_ready_callbacks(timeout_sec=0)
            except TimeoutException:
                return
            handler()
            if handler.exception() is not None:
                raise handler.exception()
            handler.result()


def _wants_info(callback: Callable[..., Any]) -> bool:
    """Whether rclpy passes this callback the message info too: it cannot take the message alone
    (the test :class:`~rclpy.subscription.Subscription` makes)."""
    try:
        inspect.signature(callback).bind(object())
    except TypeError:
        return True
    return False


def _take_all(subscription: Subscription, with_info: bool) -> None:
    """Call the subscription's callback for each message queued now, as the base class would."""
    callback, msg_type, raw = subscription.callback, subscription.msg_type, subscription.raw
    try:
        with subscription.handle:
            take = subscription.handle.take_message
            while (taken := take(msg_type, raw)) is not None:
                if with_info:
                    callback(*taken)
                else:
                    callback(taken[0])
    except InvalidHandle:  # destroyed by one of its own callbacks
        pass
