"""What every tankcar node process does: discovery default, ``main()`` body, CPU time.

Discovery: every tankcar process talks to ``LOCALHOST`` only, unless the
user chose a range (``ROS_AUTOMATIC_DISCOVERY_RANGE``) or static peers
(``ROS_STATIC_PEERS``) on purpose; nodes apply that default to their own
process before ``rclpy.init`` (:func:`apply_discovery_default`, called by
:func:`run_node`).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import faulthandler
import functools
import math
import os
import re
import signal
import sys
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from typing import Any, NamedTuple

from tankcar_ros.errors import NodeError
from tankcar_ros.executor import LeanExecutor, StopFlag

__all__ = ['DEFAULT_DISCOVERY_RANGE', 'DISCOVERY_VARIABLES', 'user_chose_discovery',
           'apply_discovery_default', 'cpu_seconds', 'drop_realtime_scheduling',
           'freeze_heap', 'middleware_teardown', 'run_node', 'TeardownDeadline',
           'TEARDOWN_REPORT', 'TEARDOWN_REPORT_GRACE', 'TEARDOWN_SIGNAL', 'TEARDOWN_TIMEOUT']

#: Discovery range applied when the user set none.
DEFAULT_DISCOVERY_RANGE = 'LOCALHOST'

#: Environment variables by which a user chooses discovery on purpose.
DISCOVERY_VARIABLES: tuple[str, ...] = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')


def user_chose_discovery(environ: Mapping[str, str]) -> bool:
    """Return True when ``environ`` sets a discovery range or static peers (an empty value is unset)."""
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
#: acknowledged). Rarely FastDDS's teardown never returns (its main thread
#: spins; seen 3 times in ~150 realtime graph runs, and about once in 700
#: starts of a test's helper process); :class:`TeardownDeadline` then ends the
#: process with the exit code it already had, instead of hanging until SIGKILL.
TEARDOWN_TIMEOUT = 5

#: Seconds between the stack report and the exit of a hung teardown.
TEARDOWN_REPORT_GRACE = 0.5

#: The signal that ends a hung teardown where no POSIX timer is available
#: (exit status ``-SIGALRM``, the node's own exit code is lost there).
TEARDOWN_SIGNAL = signal.SIGALRM

#: The line :mod:`faulthandler` writes first when a teardown deadline expires
#: (``Timeout (0:00:05)!``), followed by every thread's Python stack; the
#: teardown's own frame is :func:`middleware_teardown`.
TEARDOWN_REPORT = re.compile(r'^Timeout \(\d+:\d\d:\d\d(?:\.\d+)?\)!$', re.MULTILINE)

_CLOCK_MONOTONIC = 1
_SIGEV_THREAD = 2


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [('it_interval', _Timespec), ('it_value', _Timespec)]


class _Sigevent(ctypes.Structure):
    """Linux ``struct sigevent`` (64 bytes) with the ``SIGEV_THREAD`` members."""

    _fields_ = [('sigev_value', ctypes.c_void_p), ('sigev_signo', ctypes.c_int),
                ('sigev_notify', ctypes.c_int), ('sigev_notify_function', ctypes.c_void_p),
                ('sigev_notify_attributes', ctypes.c_void_p), ('_pad', ctypes.c_int * 8)]


class _TimerCalls(NamedTuple):
    create: Any   # timer_create
    settime: Any  # timer_settime
    delete: Any   # timer_delete
    exit: Any     # _exit


@functools.cache
def _libc_timer_calls() -> _TimerCalls | None:
    """Return the C library's POSIX timer calls and ``_exit``, or None (looked up once per process)."""
    if not sys.platform.startswith('linux'):
        return None
    libc = lib = ctypes.CDLL(None, use_errno=True)
    if not hasattr(libc, 'timer_create'):  # glibc < 2.34 has the timer calls in librt
        name = ctypes.util.find_library('rt')
        try:
            lib = ctypes.CDLL(name, use_errno=True) if name else None
        except OSError:
            lib = None
    try:
        return _TimerCalls(lib.timer_create, lib.timer_settime, lib.timer_delete, libc._exit)
    except AttributeError:  # no librt either (or no _exit)
        return None


class TeardownDeadline:
    """End this process with its own exit code if the middleware teardown outlasts ``timeout``.

    Once a node has closed, its outputs are complete and its exit code is
    known; what follows (``destroy_node``, ``rclpy`` shutdown) can only fail
    by never returning. Armed, and not disarmed within ``timeout`` s:

    1. :mod:`faulthandler` writes ``Timeout (H:MM:SS)!`` and every thread's
       Python stack to stderr (:data:`TEARDOWN_REPORT`);
    2. :data:`TEARDOWN_REPORT_GRACE` s later a POSIX timer
       (``timer_create`` with ``SIGEV_THREAD``) calls the C library's
       ``_exit(code)`` on a thread of its own.

    Neither needs the GIL or the main thread, so a stuck call that holds the
    GIL cannot block them (a Python thread or signal handler could not run).
    Exiting skips the rest of the teardown: FastDDS shared-memory files may
    remain in /dev/shm, as after a SIGKILL. Without POSIX timers (not
    Linux), ``SIGALRM`` with its default action ends the process instead
    (status ``-SIGALRM``; the code is lost).

    Use as a context manager around the teardown, never around work whose
    outputs are not yet written::

        with TeardownDeadline(code):
            middleware_teardown(node, executor)

    Args:
        code: exit status to end with, 0-255 (the node's own result).
        timeout: seconds the teardown may take, > 0.
        file: where the stack report goes, a file object or descriptor
            (default ``sys.stderr``).

    Raises:
        NodeError: ``code`` or ``timeout`` out of range.
    """

    def __init__(self, code: int, timeout: float = TEARDOWN_TIMEOUT, *,
                 file: Any = None) -> None:
        if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code <= 255:
            raise NodeError(f'teardown exit code must be an int in 0..255, got {code!r}')
        if (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                or not math.isfinite(timeout) or timeout <= 0):
            raise NodeError(f'teardown timeout must be > 0 s, got {timeout!r}')
        self.code = code
        self.timeout = float(timeout)
        self.file = file
        self.mechanism = ''  # 'timer' or 'alarm' while armed
        self._timer = ctypes.c_void_p()
        self._calls = _libc_timer_calls()

    def arm(self) -> None:
        """Start the deadline (a second call restarts it)."""
        self.disarm()
        faulthandler.dump_traceback_later(self.timeout, exit=False,
                                          file=sys.stderr if self.file is None else self.file)
        if self._calls is not None:
            calls = self._calls
            # SIGEV_THREAD calls fn(union sigval) on a new thread; the union is
            # passed in the first integer argument register (x86-64, aarch64),
            # where _exit(int) reads its status: sival_int = code
            event = _Sigevent(sigev_value=self.code, sigev_notify=_SIGEV_THREAD,
                              sigev_notify_function=ctypes.cast(calls.exit, ctypes.c_void_p).value)
            if calls.create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(self._timer)) == 0:
                at = self.timeout + TEARDOWN_REPORT_GRACE
                spec = _Itimerspec(it_value=_Timespec(int(at), round((at % 1) * 1e9)))
                if calls.settime(self._timer, 0, ctypes.byref(spec), None) == 0:
                    self.mechanism = 'timer'
                    return
                calls.delete(self._timer)
        signal.signal(TEARDOWN_SIGNAL, signal.SIG_DFL)
        signal.alarm(max(1, math.ceil(self.timeout + TEARDOWN_REPORT_GRACE)))
        self.mechanism = 'alarm'

    def disarm(self) -> None:
        """Cancel the deadline (the teardown returned in time); no-op when not armed."""
        if self.mechanism == 'timer':
            self._calls.delete(self._timer)
        elif self.mechanism == 'alarm':
            signal.alarm(0)
        if self.mechanism:
            faulthandler.cancel_dump_traceback_later()
        self.mechanism = ''

    def __enter__(self) -> TeardownDeadline:
        self.arm()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disarm()


def middleware_teardown(node: Any = None, executor: Any = None, context: Any = None) -> None:
    """Destroy ``node``, shut ``executor`` down, then shut rclpy (``context``) down.

    A function of its own so that a teardown deadline's stack report names
    it (:class:`TeardownDeadline`). rclpy is shut down even when a destroy
    call raises (the error then propagates).
    """
    import rclpy
    try:
        if node is not None:
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
    finally:
        rclpy.try_shutdown(context=context)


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


def run_node(make_node: Callable[[StopFlag], Any], args: Sequence[str] | None = None,
             name: str = 'node') -> int:
    """Return ``main()`` body of a tankcar node: init, spin with :class:`LeanExecutor`, shut down.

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
    apply_discovery_default()
    from tankcar_ros.blas import limit_blas_threads
    limit_blas_threads(1)   # small products only: BLAS worker threads cost (tankcar_ros.blas)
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
        if node is not None:
            try:
                code = max(code, int(node.close() or 0))
            except Exception as exc:  # noqa: BLE001 - report, keep shutting down
                print(f'{name}: error while closing: {exc}', file=sys.stderr, flush=True)
                code = max(code, 1)
        drop_realtime_scheduling()
        # the outputs are written and the code is known: a hung middleware
        # teardown ends the process with that code
        with TeardownDeadline(min(code, 255)):
            middleware_teardown(node, executor)
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_DFL)
    return code
