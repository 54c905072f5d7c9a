"""A single-threaded executor for the control loop: one wait, then everything that is ready.

rclpy's :class:`~rclpy.executors.SingleThreadedExecutor` runs one callback per wait, rebuilds the wait set from
every entity of every node before each wait, and wraps each callback in a :class:`~rclpy.task.Task` whose
bookkeeping wakes the next wait at once. A lockstep step is two messages (state out, command in), so that is paid
several times a step: about half of the step's ROS overhead in one process (``bench/sim_step_overhead.py``).

:class:`LeanExecutor` keeps the same contract (add nodes, ``spin``, ``spin_once``, ``spin_until_future_complete``,
``create_task``, ``shutdown``) and changes how the work is found: it waits once on every entity of its nodes,
then runs all that is ready. Subscriptions with a plain-function callback are taken and called in place, under their
callback group; timers, services, clients, guard conditions, waitables and coroutine callbacks go through rclpy's
own handlers, so they behave as they do under ``SingleThreadedExecutor``. The list of entities to wait on is kept
(their handles held) until a node or an entity comes or goes, instead of being gathered again for every wait; an
entity destroyed meanwhile is released by the spinning thread at its next wait. Services and QoS-event handlers
(most of a node's entities, rarely ready) are left out of a busy loop's waits except once every 10 ms; an idle
executor waits on everything. One thread spins it.

It builds on rclpy 7.1's (Jazzy's) executor internals: the nodes' entity lists, ``Executor._make_handler`` and the
``_take_*`` functions. tests/test_executor.py runs each of its tests under both executors, so a change there shows.
"""

from __future__ import annotations

import ctypes
import inspect
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack

from rclpy.event_handler import EventHandler
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor, TimeoutObject
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.utilities import timeout_sec_to_nsec

__all__ = ["LeanExecutor", "tighten_timer_slack"]

InvalidHandle = _rclpy.InvalidHandle


def tighten_timer_slack(slack_ns: int = 1000) -> bool:
    """Have Linux end this thread's timed waits within ``slack_ns`` of their deadline; True where it could.

    The default slack, 50 µs, is added to every timed wait a thread makes: DDS's and the executor's waits, each
    timer tick. Threads started afterwards inherit it (call it before ``rclpy.init`` for DDS's own threads).
    SCHED_FIFO threads have no slack at all. Elsewhere than Linux this does nothing.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
        return prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), ctypes.c_ulong(0), ctypes.c_ulong(0),
                     ctypes.c_ulong(0)) == 0
    except (OSError, AttributeError):
        return False


_PR_SET_TIMERSLACK = 29


class _WaitPlan:
    """What one wait covers: each entity with its node and handle pointer, the handles held while the plan is used.

    Holding a handle defers its destruction (rclpy destroys a handle in use when it is released), so an entity
    destroyed while the plan holds it stays valid for rcl until the plan is closed.
    """

    KINDS = ("subscription", "timer", "client", "service", "guard_condition")  # the order of _entity_lists

    def __init__(self, nodes: list, can_execute: Callable) -> None:
        self.held = ExitStack()
        try:
            self._gather(nodes, can_execute)
        except BaseException:
            self.held.close()
            raise

    def _gather(self, nodes: list, can_execute: Callable) -> None:
        self.nodes = nodes
        self.lists = [tuple(list(entities) for entities in _entity_lists(node)) for node in nodes]  # copies
        self.complete = True  # every listed entity is in the wait
        self.entries: dict[str, list] = {kind: [] for kind in self.KINDS}
        self.waitables: list = []
        self.cold_waitables: list = []  # QoS event handlers: one event each
        extra = [0] * 6
        for node, lists in zip(nodes, self.lists):
            for kind, entities in zip(self.KINDS, lists):
                for entity in entities:
                    if not can_execute(entity):
                        self.complete = False
                        continue
                    try:
                        self.held.enter_context(entity.handle)
                    except InvalidHandle:  # destroyed since it was listed
                        self.complete = False
                        continue
                    self.entries[kind].append((entity, node, entity.handle.pointer))
            for waitable in lists[_WAITABLES]:
                if not can_execute(waitable):
                    self.complete = False
                    continue
                try:
                    self.held.enter_context(waitable)
                except InvalidHandle:
                    self.complete = False
                    continue
                if isinstance(waitable, EventHandler):
                    self.cold_waitables.append((waitable, node))
                    continue
                counts = waitable.get_num_entities()
                for i, count in enumerate((counts.num_subscriptions, counts.num_guard_conditions, counts.num_timers,
                                           counts.num_clients, counts.num_services, counts.num_events)):
                    extra[i] += count
                self.waitables.append((waitable, node))
        e = self.entries
        # What the wait reads back: a ready pointer's entry and its place in its list (the order callbacks run in).
        self.by_pointer = {kind: {pointer: (place, entity, node)
                                  for place, (entity, node, pointer) in enumerate(e[kind])} for kind in self.KINDS}
        self.handles = {kind: [entity.handle for entity, _, _ in e[kind]] for kind in self.KINDS}
        hot = (len(e["subscription"]) + extra[0], len(e["guard_condition"]) + 2 + extra[1],  # + 2: own guards
               len(e["timer"]) + extra[2], len(e["client"]) + extra[3], extra[4], extra[5])
        # The wait set's sizes without and with the cold entities (services, QoS events).
        self.sizes = {False: hot, True: (*hot[:4], hot[4] + len(e["service"]), hot[5] + len(self.cold_waitables))}

    def matches(self, nodes: list) -> bool:
        """Whether ``nodes`` and each one's entities are still those the plan was made from."""
        if nodes != self.nodes:
            return False
        return all(_entity_lists(node) == lists for node, lists in zip(nodes, self.lists))  # tuple == tuple of lists

    def close(self) -> None:
        self.held.close()


_WAITABLES = len(_WaitPlan.KINDS)  # index of the waitables in _entity_lists
_RUN_ORDER = ("timer", "subscription", "guard_condition", "client", "service")  # after the waitables, as rclpy
_HOT_KINDS = ("subscription", "timer", "client", "guard_condition")  # in every wait; services not always


def _entity_lists(node) -> tuple:
    # The node's own lists, not its generator properties: comparing them is what makes a kept plan cheap to check.
    waitables = getattr(node, "_Node__waitables", None)
    return (node._subscriptions, node._timers, node._clients, node._services, node._guards,
            waitables if waitables is not None else list(node.waitables))


class LeanExecutor(SingleThreadedExecutor):
    """Runs every ready callback of its nodes after each wait, in the thread that spins it.

    :param context: the context the executor waits in (default: the global one).
    """

    def __init__(self, *, context=None) -> None:
        super().__init__(context=context)
        self._plan: _WaitPlan | None = None
        self._plan_lock = threading.RLock()  # the spinning thread holds it while it builds and waits on the plan
        self._wait_sets: dict[tuple, object] = {}  # by size: one without the cold entities, one with
        self._cold_due = 0  # monotonic ns of the next wait that includes services and QoS events

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        with self._shutdown_lock:
            if not self._is_shutdown:
                self._is_shutdown = True
                self._guard.trigger()  # wakes the spinning thread's wait
        with self._plan_lock:  # taken once that wait is over; before rclpy destroys the guards it waits on
            self._close_plan()
        return super().shutdown(timeout_sec)

    def remove_node(self, node) -> None:
        super().remove_node(node)
        # Let go of the node's handles now, unless the spinning thread is in its wait (it rebuilds the plan next).
        if self._plan_lock.acquire(blocking=False):
            try:
                self._close_plan()
            finally:
                self._plan_lock.release()

    def _close_plan(self) -> None:
        if self._plan is not None:
            self._plan.close()
            self._plan = None

    def _spin_once_impl(self, timeout_sec: float | TimeoutObject | None = None,
                        wait_condition: Callable[[], bool] = lambda: False) -> None:
        # As rclpy's executors: wait until some callback ran, the timeout passed, or the condition holds.
        if isinstance(timeout_sec, TimeoutObject):
            timeout_sec = timeout_sec.timeout
        timeout_nsec = timeout_sec_to_nsec(timeout_sec)
        deadline = time.monotonic_ns() + timeout_nsec if timeout_nsec > 0 else None
        while not self._is_shutdown and not wait_condition():
            nodes = self.get_nodes()
            if self._run_pending_tasks(nodes):
                self._wait_and_run(nodes, 0)  # a task finished; then what is ready already, without blocking
                return
            if deadline is not None:
                timeout_nsec = max(0, deadline - time.monotonic_ns())
            if self._wait_and_run(nodes, timeout_nsec) or timeout_nsec == 0:
                return

    def _run_pending_tasks(self, nodes) -> bool:
        """Resume tasks in progress (``create_task`` coroutines, callbacks awaiting a future); True if one finished.

        A task still waiting on its future afterwards does not count: the wait that follows blocks as usual, and the
        future's completion wakes it."""
        if not self._tasks:
            return False
        with self._tasks_lock:
            self._tasks = [entry for entry in self._tasks if not entry[0].done()]
            tasks = list(self._tasks)
        finished = False
        for task, _entity, node in reversed(tasks):
            if not task.executing() and not task.done() and (node is None or node in nodes):
                self._run(task)
                finished |= task.done()
        return finished

    def _run(self, task) -> None:
        task()
        if task.exception() is not None:
            raise task.exception()

    def _wait_and_run(self, nodes, timeout_nsec: int) -> bool:
        """Wait up to ``timeout_nsec`` (-1: for ever), then run every ready callback; True if any ran."""
        with self._plan_lock:
            if self._is_shutdown:
                return False
            for node in nodes:
                for gc in node._guards:
                    if gc._executor_triggered:
                        gc.trigger()  # triggered before but not handled: wake this wait for it again
            if self._plan is None or not self._plan.matches(nodes):
                self._close_plan()
                plan = _WaitPlan(nodes, self.can_execute)
                # Kept only when it left nothing out: an entity whose callback is in progress, whose group is
                # busy, or whose handle was destroyed gets a plan of the moment, as rclpy gathers one every wait.
                if plan.complete:
                    self._plan = plan
            else:
                plan = self._plan
            now = time.monotonic_ns()
            with_cold = now >= self._cold_due
            if with_cold:
                self._cold_due = now + self.COLD_PERIOD_NS
            elif timeout_nsec < 0 or timeout_nsec > self._cold_due - now:
                timeout_nsec = self._cold_due - now  # then a wait that includes them
            try:
                work = self._wait(plan, timeout_nsec, with_cold)
            finally:
                if plan is not self._plan:
                    plan.close()
        ran = False
        for take, entity, node, kind in work:
            if self._is_shutdown:
                break
            if entity not in _entity_lists(node)[kind]:
                continue  # destroyed by a callback that ran before it in this round
            if take is None:
                called = self._take_and_call(entity, node)
            elif entity.callback_group.can_execute(entity):
                self._run(self._make_handler(entity, node, take))
                called = True
            else:
                called = False
            if not called:  # ready but not run (group busy, handle gone): the next wait must not spin on it
                with self._plan_lock:
                    self._close_plan()
            ran |= called
        return ran

    # Services and QoS events are rarely ready, and a node has a dozen of them (parameters, lifecycle; an event
    # handler per publisher and subscription): adding and reading them cost more than the rest of a wait. So a
    # busy loop leaves them out of its waits except once in this period; a wait that includes them is never
    # shortened, so an idle executor still blocks on everything and answers a request at once.
    COLD_PERIOD_NS = 10_000_000

    def _wait(self, plan: _WaitPlan, timeout_nsec: int, with_cold: bool = True) -> list:
        """Wait on ``plan`` (its services and QoS events only ``with_cold``); the ready entities as (take function,
        or None for a subscription; entity; node; index of its list in :func:`_entity_lists`)."""
        own_guards = (self._guard, self._sigint_gc)
        kinds = _WaitPlan.KINDS if with_cold else _HOT_KINDS
        with ExitStack() as in_use:
            for gc in own_guards:
                in_use.enter_context(gc.handle)
            in_use.enter_context(self._context.handle)
            size = plan.sizes[with_cold]
            wait_set = self._wait_sets.get(size)
            if wait_set is None:
                if len(self._wait_sets) >= 4:  # entities came and went: keep only what is in use
                    self._wait_sets.clear()
                wait_set = self._wait_sets[size] = _rclpy.WaitSet(*size, self._context.handle)
            wait_set.clear_entities()
            entries = plan.entries
            for kind in kinds:
                add = getattr(wait_set, f"add_{kind}")
                for handle in plan.handles[kind]:
                    add(handle)
            for gc in own_guards:
                wait_set.add_guard_condition(gc.handle)
            waitables = plan.waitables + plan.cold_waitables if with_cold else plan.waitables
            for waitable, _ in waitables:
                waitable.add_to_wait_set(wait_set)

            wait_set.wait(timeout_nsec)
            if self._is_shutdown:
                return []
            if not self._context.ok():
                raise ExternalShutdownException()

            # Read while every handle is held; in the order rclpy's executors run it. Only the ready pointers are
            # looked at (a node has a dozen services, rarely one ready).
            for pointer in wait_set.get_ready_entities("guard_condition"):
                found = plan.by_pointer["guard_condition"].get(pointer)
                if found is not None:
                    found[1]._executor_triggered = True  # a guard condition is taken by the wait itself
            work = [(self._take_waitable, w, node, _WAITABLES) for w, node in waitables if w.is_ready(wait_set)]
            for kind in _RUN_ORDER:
                if kind not in kinds:
                    continue
                index = _WaitPlan.KINDS.index(kind)
                if kind == "guard_condition":  # triggered now, or before and not handled yet
                    ready = [(entity, node) for entity, node, _ in entries[kind] if entity._executor_triggered]
                else:
                    by_pointer = plan.by_pointer[kind]
                    found = [by_pointer[p] for p in wait_set.get_ready_entities(kind) if p in by_pointer]
                    if len(found) > 1:
                        found.sort(key=lambda entry: entry[0])
                    ready = [(entity, node) for _, entity, node in found
                             if kind != "timer" or entity.handle.is_timer_ready()]
                for entity, node in ready:
                    work.append((self._take_function(kind, entity), entity, node, index))
        return work

    def _take_function(self, kind: str, entity):
        """How rclpy's executor takes ``entity``; None for a subscription called in place (a plain callback)."""
        if kind == "subscription":
            return self._take_subscription if inspect.iscoroutinefunction(entity.callback) else None
        return {"timer": self._take_timer, "guard_condition": self._take_guard_condition,
                "client": self._take_client, "service": self._take_service}[kind]

    def _take_and_call(self, subscription: Subscription, node) -> bool:
        """Take one message and call the subscription's plain callback with it in place; True if it was called."""
        group = subscription.callback_group
        if not group.beginning_execution(subscription):
            return False  # its group is busy in another executor's thread: ready again at the next wait
        try:
            with self._work_tracker:
                try:
                    with subscription.handle:
                        taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                except InvalidHandle:  # destroyed by a callback run before it in this round
                    return False
                if taken is None:
                    return False
                if subscription._callback_type is Subscription.CallbackType.MessageOnly:
                    subscription.callback(taken[0])
                else:
                    subscription.callback(*taken)
                return True
        finally:
            group.ending_execution(subscription)
