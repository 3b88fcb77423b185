"""A lean single-threaded spin loop for rclpy nodes, and the stop flag that ends it.

Why not ``SingleThreadedExecutor``: it rebuilds a wait set and a task per
callback in Python (~100 us); measured on the 2-core target with the
5-process lockstep graph, the stock executor runs ~670 steps/s, this loop
with raw CDR ~1400 steps/s, and in one process 750 versus 6000-7000 steps/s
(docs/interfaces.md, ``benchmarks/bench_graph.py``).
"""
from __future__ import annotations

import signal
import time
from collections.abc import Callable
from typing import Any

__all__ = ['StopFlag', 'LeanExecutor']


class StopFlag:
    """SIGINT/SIGTERM -> a flag the spin loop polls (rclpy's own handlers disabled).

    rclpy's handler would shut the context down at once, so a node could not
    wait for its last messages to be acknowledged or write its statistics.
    A second signal raises ``KeyboardInterrupt`` (stop now).
    """

    def __init__(self) -> None:
        self.requested = 0
        self._previous: dict[int, Any] = {}

    def install(self) -> 'StopFlag':
        """Install the handlers (main thread only); return self."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, _frame: object) -> None:
        self.requested += 1
        if self.requested > 1:
            raise KeyboardInterrupt

    def restore(self) -> None:
        """Put the previous handlers back."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def __bool__(self) -> bool:
        return self.requested > 0


class LeanExecutor:
    """Single-threaded spin loop over the subscriptions of one or more nodes.

    Each wake-up takes every ready message of every subscription and calls
    that subscription's own callback (raw or typed, with or without
    ``MessageInfo``), in the order the subscriptions were created. Nodes may
    define ``lean_deadline() -> float | None`` (a ``time.monotonic()``
    instant) and ``lean_tick(now)``; the loop wakes up at the earliest
    deadline and calls ``lean_tick`` of every node whose deadline passed.
    Services, timers and other waitables (parameter services) are served
    every ``service_period`` s by a stock ``SingleThreadedExecutor``.

    Args:
        context: rclpy context (default: the global one).
        max_wait: longest blocking wait, s (bounds the reaction to a stop request).
        service_period: seconds between service/timer rounds.
        drain: True = take every queued message of a ready subscription per
            wake-up (a burst costs one round); False = one message per ready
            subscription per wake-up (the rest make the next wait return at
            once), which saves the empty take that ends each drain: the
            lockstep chain in one process never queues more than one.
        chase: True = after a round that dispatched anything, the next
            :meth:`spin_once` takes once from every subscription without a
            wait (an empty take costs ~0.4 us, a wait round ~10 us of Python);
            only a sweep that finds nothing goes back to waiting. For nodes
            in one process, whose publishes are delivered synchronously:
            the answer to a callback's message is already queued.
    """

    def __init__(self, context: Any = None, max_wait: float = 0.1,
                 service_period: float = 0.25, drain: bool = True, chase: bool = False) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.utilities import get_default_context
        self.context = context or get_default_context()
        self.max_wait = float(max_wait)
        self.service_period = float(service_period)
        self.drain = bool(drain)
        self.chase = bool(chase)
        self._chasing = False
        self.nodes: list[Any] = []
        self._passive: set[int] = set()
        self.hooks: list[Callable[[], None]] = []
        self._services = SingleThreadedExecutor(context=self.context)
        self._entities: list[tuple[Any, Any, bool, Callable[..., None], bool]] = []
        self._handles: list[Any] = []
        self._by_pointer: dict[int, tuple[Any, Any, bool, Callable[..., None], bool]] = {}
        self._order: dict[int, int] = {}
        self._timed: list[Any] = []
        self._wait_set = None

    def add_node(self, node: Any, *, wait: bool = True) -> None:
        """Spin ``node`` too (after it created all its subscriptions).

        Args:
            node: the node.
            wait: False = leave its subscriptions out of the wait set: the
                owner takes their messages itself (e.g. a recorder draining
                its queues in batches from a hook), so they neither wake the
                loop nor cost a wait-set entry and an empty take every round.
                Services and timers are still served.
        """
        self.nodes.append(node)
        if not wait:
            self._passive.add(id(node))
        self._services.add_node(node)
        self.refresh()

    def add_hook(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` after every wake-up (e.g. a bag writer's periodic flush)."""
        self.hooks.append(hook)

    def refresh(self) -> None:
        """Re-read the nodes' subscriptions (call after creating more)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.subscription import Subscription
        subs = [s for node in self.nodes if id(node) not in self._passive
                for s in node.subscriptions]
        self._entities = [
            (s.handle, s.msg_type, bool(s.raw), s.callback,
             s._callback_type is Subscription.CallbackType.WithMessageInfo) for s in subs]
        self._handles = [e[0] for e in self._entities]
        self._by_pointer = {e[0].pointer: e for e in self._entities}
        self._order = {e[0].pointer: i for i, e in enumerate(self._entities)}
        self._wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, self.context.handle)
        self._timed = [n for n in self.nodes if hasattr(n, 'lean_deadline')]

    def spin_once(self, timeout: float | None = None) -> int:
        """Wait up to ``timeout`` s (default ``max_wait``, capped by node deadlines) and dispatch.

        Returns:
            The number of messages dispatched.

        Raises:
            ExternalShutdownException: the context was shut down.
        """
        # Hot path (runs 1-3 times per lockstep step): keep it free of
        # per-call allocations beyond what rclpy needs.
        dispatched = 0
        if self._chasing:
            # the last round dispatched and this process delivers to its own
            # subscriptions synchronously: take from every subscription once
            # (an empty take is ~0.4 us, a wait round ~10 us)
            for handle, msg_type, raw, callback, with_info in self._entities:
                taken = handle.take_message(msg_type, raw)
                if taken is not None:
                    dispatched += 1
                    callback(*taken) if with_info else callback(taken[0])
        else:
            now = time.monotonic()
            wait = self.max_wait if timeout is None else min(float(timeout), self.max_wait)
            for node in self._timed:
                deadline = node.lean_deadline()
                if deadline is not None and deadline - now < wait:
                    wait = max(0.0, deadline - now)
            ws = self._wait_set
            ws.clear_entities()
            for handle in self._handles:
                ws.add_subscription(handle)
            ws.wait(int(wait * 1e9))
            ready = ws.get_ready_entities('subscription')
            if ready:
                by_pointer = self._by_pointer
                drain = self.drain
                # in creation order; drain each (a burst is handled in one wake-up)
                for pointer in sorted(ready, key=self._order.__getitem__):
                    handle, msg_type, raw, callback, with_info = by_pointer[pointer]
                    taken = handle.take_message(msg_type, raw)
                    while taken is not None:
                        dispatched += 1
                        callback(*taken) if with_info else callback(taken[0])
                        taken = handle.take_message(msg_type, raw) if drain else None
        self._chasing = self.chase and dispatched > 0
        now = time.monotonic()
        for node in self._timed:
            deadline = node.lean_deadline()
            if deadline is not None and deadline <= now:
                node.lean_tick(now)
        for hook in self.hooks:
            hook()
        if now >= self._next_service:
            # a few times a second: services/timers, and notice a shut-down context
            self._next_service = now + self.service_period
            from rclpy.executors import ExternalShutdownException
            if not self.context.ok():
                raise ExternalShutdownException()
            self._services.spin_once(timeout_sec=0.0)
        return dispatched

    _next_service = 0.0

    def spin(self, until: Callable[[], bool] = lambda: False, stop: StopFlag | None = None) -> None:
        """Spin until ``until()`` is true or ``stop`` was requested.

        Raises:
            ExternalShutdownException: the context was shut down.
        """
        while not until() and not (stop is not None and stop):
            self.spin_once()

    def shutdown(self) -> None:
        """Release the helper executor (nodes stay alive)."""
        self._services.shutdown(timeout_sec=0.0)
