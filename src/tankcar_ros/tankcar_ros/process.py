"""What every tankcar node process does: discovery default, ``main()`` body, CPU time.

Discovery: every tankcar process talks to ``LOCALHOST`` only, unless the
user chose a range (``ROS_AUTOMATIC_DISCOVERY_RANGE``) or static peers
(``ROS_STATIC_PEERS``) on purpose; nodes apply that default to their own
process before ``rclpy.init`` (:func:`apply_discovery_default`, called by
:func:`run_node`).
"""
from __future__ import annotations

import os
import signal
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from typing import Any

from tankcar_ros.errors import NodeError
from tankcar_ros.executor import LeanExecutor, StopFlag

__all__ = ['DEFAULT_DISCOVERY_RANGE', 'DISCOVERY_VARIABLES', 'user_chose_discovery',
           'apply_discovery_default', 'arm_teardown_alarm', 'cpu_seconds',
           'drop_realtime_scheduling', 'freeze_heap',
           'run_node', 'TEARDOWN_SIGNAL', 'TEARDOWN_TIMEOUT']

#: Discovery range applied when the user set none.
DEFAULT_DISCOVERY_RANGE = 'LOCALHOST'

#: Environment variables by which a user chooses discovery on purpose.
DISCOVERY_VARIABLES: tuple[str, ...] = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')


def user_chose_discovery(environ: Mapping[str, str]) -> bool:
    """True when ``environ`` sets a discovery range or static peers (an empty value is unset)."""
    return any(environ.get(name, '').strip() for name in DISCOVERY_VARIABLES)


def apply_discovery_default(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Apply the LOCALHOST default to this process's environment (call before ``rclpy.init``).

    Args:
        environ: mapping to modify; ``None`` = ``os.environ``.

    Returns:
        The discovery range now in force (``None`` when only static peers are set).
    """
    environ = os.environ if environ is None else environ
    if not user_chose_discovery(environ):
        environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = DEFAULT_DISCOVERY_RANGE
    return environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or None


def cpu_seconds() -> float:
    """CPU time (user + system, all threads incl. DDS) this process used so far, s."""
    import resource
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def freeze_heap() -> None:
    """Move everything allocated at startup out of the garbage collector's reach.

    A full collection over the startup heap (numpy, scipy, rclpy) takes
    milliseconds -- a latency spike in realtime mode; the loop itself
    allocates only short-lived arrays.
    """
    import gc
    gc.collect()
    gc.freeze()


#: Seconds the middleware teardown (``destroy_node``, ``rclpy`` shutdown) may
#: take once a node has closed (statistics written, last messages
#: acknowledged). Rarely FastDDS's teardown never returns (seen 3 times in
#: ~150 realtime graph runs, and in a test's helper process); the process then
#: ends itself with :data:`TEARDOWN_SIGNAL`, whose default action needs no
#: Python (the stuck call may hold the GIL), instead of hanging until SIGKILL.
TEARDOWN_TIMEOUT = 5

#: The signal that ends a node whose teardown hung (exit status ``-SIGALRM``).
TEARDOWN_SIGNAL = signal.SIGALRM


def drop_realtime_scheduling() -> int:
    """Put every thread of this process back on normal (``SCHED_OTHER``) scheduling.

    For the teardown, once a node's loop is over: at a shared SCHED_FIFO
    priority a middleware thread that busy-waits on another (seen: a FastDDS
    thread spinning while its peer could not run) is never preempted by it,
    so the teardown can live-lock; time-sliced threads cannot.

    Returns:
        The number of threads changed (0 where the OS has no such call).
    """
    if not hasattr(os, 'sched_setscheduler'):
        return 0
    changed = 0
    try:
        tids = os.listdir('/proc/self/task')
    except OSError:
        return 0
    for tid in tids:
        try:
            if os.sched_getscheduler(int(tid)) != os.SCHED_OTHER:
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
                changed += 1
        except OSError:  # the thread ended meanwhile
            pass
    return changed


def arm_teardown_alarm(timeout: int = TEARDOWN_TIMEOUT) -> None:
    """End this process with :data:`TEARDOWN_SIGNAL` in ``timeout`` s unless ``signal.alarm(0)``.

    For the middleware teardown after a node's work is complete: its
    outputs are written, so ending the process loses nothing but the
    teardown itself (FastDDS shared-memory files may remain in /dev/shm, as
    after a SIGKILL).
    """
    signal.signal(TEARDOWN_SIGNAL, signal.SIG_DFL)
    signal.alarm(int(timeout))


def run_node(make_node: Callable[[StopFlag], Any], args: Sequence[str] | None = None,
             name: str = 'node') -> int:
    """``main()`` body of a tankcar node: init, spin with :class:`LeanExecutor`, shut down.

    ``make_node(stop)`` returns a node with ``finished() -> bool`` and
    ``close() -> int`` (flush, write statistics, return the exit code) and
    optionally ``start()`` (called once before spinning, e.g. to wait for
    the graph). The node runs until it is finished or SIGINT/SIGTERM arrives.

    Args:
        make_node: node factory (called after ``rclpy.init``).
        args: command line (default ``sys.argv``; ROS arguments after ``--ros-args``).
        name: label of error messages.

    Returns:
        The exit code: 0, or 1 after an error (printed as one line on stderr).
    """
    import sys

    apply_discovery_default()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    stop = StopFlag()
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    stop.install()
    node = None
    code = 0
    executor = None
    try:
        node = make_node(stop)
        # collect and build the loop before start(): a node's start may publish
        # (the plant's state 0), and a full collection then would hold its answer
        freeze_heap()
        executor = LeanExecutor()
        executor.add_node(node)
        if hasattr(node, 'start'):
            node.start()
        executor.spin(until=node.finished, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (NodeError, ValueError, OSError, ParameterException) as exc:
        # ValueError covers the *Error classes of the cores (params, track, gains, ...);
        # ParameterException a ROS parameter of the wrong type
        print(f'{name}: error: {exc}', file=sys.stderr, flush=True)
        code = 1
    finally:
        stop.restore()
        for signum in (signal.SIGINT, signal.SIGTERM):  # do not cut the close short
            signal.signal(signum, signal.SIG_IGN)
        try:
            if node is not None:
                try:
                    code = max(code, int(node.close() or 0))
                except Exception as exc:  # noqa: BLE001 - report, keep shutting down
                    print(f'{name}: error while closing: {exc}', file=sys.stderr, flush=True)
                    code = max(code, 1)
            drop_realtime_scheduling()
            arm_teardown_alarm()
            if node is not None:
                node.destroy_node()
            if executor is not None:
                executor.shutdown()
        finally:
            rclpy.try_shutdown()
            signal.alarm(0)
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, signal.SIG_DFL)
    return code
