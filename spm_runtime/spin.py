"""How the nodes are spun: rclpy's EventsExecutor in short slices, or a lean wait-set loop.

EventsExecutor (rclpy.experimental) costs less CPU per message than the
SingleThreadedExecutor for this lockstep traffic, but its spin() was seen here not to return
on SIGINT (rclpy 9.1, Kilted); spinning in slices with spin_once exits cleanly on Ctrl-C /
SIGTERM (rclpy's signal handlers shut the context down).

:class:`TakeLoop` serves nodes that only have subscriptions (the launched controllers, the
simulator): one rcl wait set over their subscriptions (as rclpy's own ``wait_for_message``
uses one), and what is waiting is taken and handled in one pass, one message per ready
subscription. It does no timers, services or futures; nodes that need those (a ``ros2 run``
controller with its parameter services, the recorder) use the executor.

:class:`CallbackLoop` serves the launched controllers: each message is taken and handled in
the middleware's thread that received it, through rcl's on-new-message callback; the main
thread only sleeps until shutdown.
"""

from __future__ import annotations

import ctypes
import functools
import signal
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import rclpy
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription

LOOPS = ("waitset", "executor")

SLICE_S = 0.1  # a loop looks at rclpy.ok() (Ctrl-C, SIGTERM) at least this often


def make_executor() -> Executor:
    return EventsExecutor()


def install_sigterm_as_shutdown() -> None:
    """SIGTERM ends the process like Ctrl-C does (orderly shutdown, files closed)."""
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())


def spin_until_shutdown(nodes: Iterable[Node], executor: Executor | None = None) -> None:
    install_sigterm_as_shutdown()
    executor = executor or make_executor()
    for node in nodes:
        executor.add_node(node)
    while rclpy.ok():
        executor.spin_once(timeout_sec=SLICE_S)


class StopRequest:
    """SIGINT/SIGTERM handler that only records the request, for processes that must stop in
    order: the launcher stops its children one group after another, the recorder still takes
    what is in flight. (A KeyboardInterrupt raised inside rclpy's C++ calls can surface as a
    RuntimeError instead, and a second Ctrl-C must not cut the orderly stop short.)"""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        self.requested = True

    def install(self) -> dict:
        """Handle SIGINT and SIGTERM; returns the previous handlers (to restore)."""
        return {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}


class Loop(Protocol):
    """What the simulator and controllers need of whatever spins them."""

    def add_node(self, node: Node) -> Any: ...

    def spin_once(self, timeout_sec: float | None = None) -> Any: ...


class SubscriptionLoop:
    """What the two loops below share: a node is served by its subscriptions, each added with
    its callback, and one that is no more needed can be retired."""

    def add_node(self, node: Node) -> None:
        """The node's subscriptions. A node with a ``stop_waiting_on`` attribute (a controller
        node) is given :meth:`retire` there, for a subscription it needs no more."""
        for sub in node.subscriptions:
            self.add(sub, sub.callback)
        if hasattr(node, "stop_waiting_on"):
            node.stop_waiting_on = self.retire

    def add(self, sub: Subscription, callback: Callable[[Any], None]) -> None:
        raise NotImplementedError

    def retire(self, sub: Subscription) -> None:
        raise NotImplementedError


class TakeLoop(SubscriptionLoop):
    """The subscriptions of some nodes in one wait set; each pass takes everything waiting."""

    def __init__(self, context: Any = None, sigint: bool = True) -> None:
        """sigint: rclpy's SIGINT handler wakes the wait (False in processes that handle
        signals themselves)."""
        self._context = context or rclpy.get_default_context()
        self._entries: dict[int, tuple[Any, type, bool, Callable[[Any], None]]] = {}
        self._handles: list[Any] = []
        self._guard = SignalHandlerGuardCondition(self._context) if sigint else None
        self._wait_set: Any = None

    def add(self, sub: Subscription, callback: Callable[[Any], None]) -> None:
        self._entries[sub.handle.pointer] = (sub.handle, sub.msg_type, sub.raw, callback)
        self._handles.append(sub.handle)
        self._wait_set = None  # rebuilt for the new size

    def retire(self, sub: Subscription) -> None:
        """Stop waiting on sub. It stays matched (the ROS graph is the same) and whatever
        reaches it is left unread. Each subscription in the wait set costs every pass: in a
        controller whose code is cold at each step, a second one (the operating point, needed
        only until it joins the run) made a pass 4-15 µs dearer (docs/design.md)."""
        if self._entries.pop(sub.handle.pointer, None) is not None:
            self._handles.remove(sub.handle)
            self._wait_set = None  # rebuilt for the new size

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Wait up to timeout_sec for a message; handle every one waiting; how many."""
        if self._wait_set is None:
            self._wait_set = _rclpy.WaitSet(len(self._handles), 1, 0, 0, 0, 0,
                                            self._context.handle)
        wait_set = self._wait_set
        wait_set.clear_entities()
        for handle in self._handles:
            wait_set.add_subscription(handle)
        if self._guard is not None:
            wait_set.add_guard_condition(self._guard.handle)
        wait_set.wait(-1 if timeout_sec is None else int(timeout_sec * 1e9))
        handled = 0
        for pointer in wait_set.get_ready_entities("subscription"):
            entry = self._entries.get(pointer)
            if entry is None:  # retired by a callback of this pass
                continue
            handle, msg_type, raw, callback = entry
            # one message per ready subscription and pass: a second one waiting makes the
            # next wait return at once (taking until empty cost a call per subscription)
            taken = handle.take_message(msg_type, raw)
            if taken is not None:
                callback(taken[0])
                handled += 1
        return handled

    def shutdown(self) -> None:
        if self._guard is not None:
            self._guard.destroy()
            self._guard = None


# rcl_event_callback_t (rmw/event_callback_type.h): void (*)(const void * user_data,
# size_t number_of_events)
EVENT_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_size_t)


@functools.cache
def rcl_library() -> ctypes.CDLL:
    """librcl as rclpy loaded it (the dynamic loader finds a loaded library by its soname).
    ctypes.CDLL releases the GIL during each call: a middleware thread waiting for the GIL
    inside a callback can finish while this process's main thread sets a callback."""
    _rclpy.WaitSet  # noqa: B018 (rclpy's extension, and with it librcl, loaded first)
    lib = ctypes.CDLL("librcl.so")
    lib.rcl_subscription_set_on_new_message_callback.argtypes = [
        ctypes.c_void_p, EVENT_CALLBACK, ctypes.c_void_p]
    lib.rcl_subscription_set_on_new_message_callback.restype = ctypes.c_int
    return lib


def keep_thread_state() -> None:
    """Called in a thread that Python did not start, inside a ctypes callback: the thread
    keeps the Python thread state ctypes made for the call. Otherwise each call makes and
    frees one (PyGILState_Ensure/Release around the callback, the count back at zero)."""
    ctypes.pythonapi.PyGILState_Ensure()


class _Served:
    """A subscription of a CallbackLoop: its handle, the C callback rcl holds (kept alive
    here), whether it was retired."""

    __slots__ = ("c_callback", "handle", "retired")

    def __init__(self, handle: Any) -> None:
        self.handle, self.c_callback, self.retired = handle, None, False


class CallbackLoop(SubscriptionLoop):
    """The subscriptions of some nodes, each message taken and handled by the middleware
    thread that received it (rcl_subscription_set_on_new_message_callback, the hook rclpy's
    EventsExecutor is built on): no wait set, and one thread woken per message instead of
    two (Fast DDS's receive thread, then the process's main thread waiting on a wait set).
    The main thread only sleeps in :meth:`spin_once` until shutdown; an exception raised by
    a callback is raised there.

    The callbacks of all subscriptions run one at a time (a lock): whatever thread delivers
    them, a node's state is never touched by two at once.
    """

    def __init__(self) -> None:
        self._lib = rcl_library()
        self._lock = threading.Lock()
        self._entries: dict[int, _Served] = {}  # by the subscription handle's pointer
        self._error: BaseException | None = None
        self._kept: set[int] = set()  # middleware threads that keep their Python thread state

    def add(self, sub: Subscription, callback: Callable[[Any], None]) -> None:
        handle, msg_type, raw = sub.handle, sub.msg_type, sub.raw
        entry = _Served(handle)
        lock, kept = self._lock, self._kept

        def on_new_messages(_user_data: int | None, count: int) -> None:
            if threading.get_ident() not in kept:
                keep_thread_state()
                kept.add(threading.get_ident())
            with lock:
                if entry.retired or self._error is not None:
                    return  # retired: left unread
                try:
                    for _ in range(count):
                        taken = handle.take_message(msg_type, raw)
                        if taken is None:
                            break
                        callback(taken[0])
                except BaseException as exc:  # raised in the main thread, by spin_once
                    self._error = exc

        entry.c_callback = EVENT_CALLBACK(on_new_messages)
        self._entries[handle.pointer] = entry
        self._set(handle, entry.c_callback)

    def retire(self, sub: Subscription) -> None:
        """Stop handling sub's messages; it stays matched and what reaches it is left unread.
        Called from a callback too: it only marks the entry (setting rcl's callback there
        would wait for the lock of another subscription's delivery)."""
        entry = self._entries.get(sub.handle.pointer)
        if entry is not None:
            entry.retired = True

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Sleep up to timeout_sec (the callbacks run meanwhile); raise a callback's error."""
        time.sleep(SLICE_S if timeout_sec is None else timeout_sec)
        if self._error is not None:
            raise self._error
        return 0

    def shutdown(self) -> None:
        """No more callbacks: rcl's callback cleared on each subscription (a delivery in
        progress finishes first)."""
        for entry in self._entries.values():
            self._set(entry.handle, None)

    def _set(self, handle: Any, callback: Any) -> None:
        ret = self._lib.rcl_subscription_set_on_new_message_callback(
            handle.pointer, callback if callback is not None else EVENT_CALLBACK(), None)
        if ret != 0:
            raise RuntimeError(f"rcl_subscription_set_on_new_message_callback returned {ret}")


def make_loop(kind: str) -> Loop:
    """"waitset" (TakeLoop) or "executor" (EventsExecutor)."""
    if kind == "waitset":
        return TakeLoop()
    if kind == "executor":
        return make_executor()
    raise ValueError(f"loop must be one of {LOOPS}, got {kind!r}")
