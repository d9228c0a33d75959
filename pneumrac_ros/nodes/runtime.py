"""The life of a node process: init, spin, signals, safe shutdown, real-time practice.

:func:`run` is the body of every ``main()``: it checks the params files of the
command line (one line naming the file and the YAML error, never rcl's
traceback), initialises rclpy, builds the node(s), spins them on one executor
until Ctrl-C, SIGTERM or :func:`request_stop`, calls each node's ``on_shutdown()``
while the context is still valid (a safe valve command can still go out), then
destroys the nodes and shuts rclpy down.

Real-time practice for the composed loop (:class:`RealtimePractice`): SCHED_FIFO
priority for every thread of the process and memory locking, each opt-in and
each a one-line warning where the system does not permit it; the garbage
collector kept out of the loop (start-up objects frozen, automatic collection
off, young generations collected by a timer between callbacks).
"""

import contextlib
import ctypes
import ctypes.util
import gc
import os
import resource
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from ..core.errors import PneumracError, ScenarioError
from ..core.params import raw_sections

__all__ = ['run', 'request_stop', 'user_args', 'params_files', 'RealtimePractice',
           'SPIN_TIMEOUT_S', 'EXIT_BAD_INPUT']

#: Longest wait inside one executor call; bounds how late a stop request is seen.
SPIN_TIMEOUT_S = 0.1
#: Exit status of a process given bad arguments or params files.
EXIT_BAD_INPUT = 2

_active = []     # the stop events of the run() calls in progress (innermost last)
_run_args = []   # the process arguments of the run() calls in progress (innermost last)


def request_stop():
    """Ask the running :func:`run` to return as after Ctrl-C (safe-state hooks run).

    Safe to call from a node callback, e.g. when an experiment has reached its end.
    """
    for stop in _active:
        stop.set()


def user_args(args=None):
    """The command-line arguments that are not ROS's (``--ros-args ...`` removed),
    without the program name, for a node's own argparse."""
    return remove_ros_args(sys.argv if args is None else list(args))[1:]


def params_files(args=None):
    """The ``--params-file`` paths of the ``--ros-args`` sections of ``args`` (default:
    the arguments of the :func:`run` in progress, else ``sys.argv``), in order."""
    if args is None:
        args = _run_args[-1] if _run_args else sys.argv
    files, in_ros, it = [], False, iter(list(args))
    for arg in it:
        if arg == '--ros-args':
            in_ros = True
        elif arg == '--':
            in_ros = False
        elif in_ros and arg == '--params-file':
            path = next(it, None)
            if path is not None:
                files.append(path)
    return files


def check_params_files(args):
    """Raise ScenarioError (one line, naming the file) for a params file of ``args`` that
    cannot be read or is not a ROS 2 params file."""
    for path in params_files(args):
        raw_sections(path)


def _make_executor(kind, context):
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            rclpy.logging.get_logger('pneumrac').warning(
                'rclpy has no EventsExecutor: using the SingleThreadedExecutor, which '
                'cannot hold 1 kHz')
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be 'events' or 'single', got {kind!r}")


@contextlib.contextmanager
def _stop_on_signals(stop, executor):
    """SIGINT and SIGTERM set ``stop`` and wake the executor; a second one acts at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        stop.set()
        executor.wake()
        # A second Ctrl-C (or `kill`) while shutting down is not ignored.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run(node_factory, args=None, executor='events'):
    """Initialise rclpy, build the node(s), spin until Ctrl-C/SIGTERM, shut down safely.

    ``node_factory()`` returns one node or a list of nodes (all spun by one
    executor); ``args`` are the process arguments (default ``sys.argv``; ROS's
    ``--ros-args`` are read by rclpy, the rest are the node's: see
    :func:`user_args`). ``executor`` is ``'events'`` (rclpy's EventsExecutor, the
    only one of this rclpy that holds 1 kHz) or ``'single'``.

    On SIGINT, SIGTERM or :func:`request_stop`, spinning ends while the context is
    still valid, so each node's optional ``on_shutdown()`` can still publish (a
    safe valve command, say; ``publisher.wait_for_all_acked()`` makes sure it left);
    then every node is destroyed and rclpy shut down. An external
    ``rclpy.shutdown()`` also ends the run (then ``on_shutdown`` cannot publish).

    Returns the exit code: 0; 1 when the node could not be built from its
    parameters; 2 when a params file of the command line cannot be used (each
    logged in one line, no traceback).
    """
    args = list(sys.argv if args is None else args)
    log = rclpy.logging.get_logger('pneumrac')
    try:
        check_params_files(args)
    except ScenarioError as exc:
        log.fatal(str(exc))
        return EXIT_BAD_INPUT
    # rclpy's own signal handlers would shut the context down before on_shutdown()
    # runs; ours only ask the loop to stop.
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        log.fatal(f'the ROS arguments cannot be used: {str(exc).splitlines()[0]}')
        return EXIT_BAD_INPUT
    context = rclpy.get_default_context()
    stop = threading.Event()
    _active.append(stop)
    _run_args.append(args)
    status = 0
    nodes = []
    ex = None
    try:
        ex = _make_executor(executor, context)
        with _stop_on_signals(stop, ex):
            try:
                built = node_factory()
                nodes = list(built) if isinstance(built, (list, tuple)) else [built]
                for node in nodes:
                    ex.add_node(node)
                # EventsExecutor.spin() of rclpy 7.1.6 busy-waits a whole core and does
                # not return on shutdown or signals: spin in bounded steps instead.
                while not stop.is_set() and context.ok():
                    ex.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            except PneumracError as exc:
                log.fatal(str(exc))
                status = 1
            finally:
                # Run in reverse of registration, each even if an earlier one raised:
                # the nodes' on_shutdown() hooks in order, the executor lets go of the
                # nodes, the nodes, the executor, rclpy. The nodes go while the executor
                # is still alive: destroy_node() wakes the executor the node still names
                # (remove_node does not clear it), and twice a node process aborted in
                # destroy_node ("Fatal Python error: Aborted") when it ran after the
                # executor's shutdown (a race: a plain shutdown-then-destroy does not
                # reproduce it).
                with contextlib.ExitStack() as cleanup:
                    cleanup.callback(rclpy.try_shutdown)
                    cleanup.callback(ex.shutdown)
                    for node in nodes:
                        cleanup.callback(node.destroy_node)
                    for node in nodes:
                        cleanup.callback(ex.remove_node, node)
                    for node in reversed(nodes):
                        hook = getattr(node, 'on_shutdown', None)
                        if callable(hook):
                            cleanup.callback(hook)
    finally:
        _active.remove(stop)
        _run_args.remove(args)
        rclpy.try_shutdown()
    return status


# ----------------------------------------------------------------------------- real-time practice

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class RealtimePractice:
    """What a 1 kHz loop in Python needs from its process, each part opt-in.

    - ``priority`` (1-99; 0 = off): SCHED_FIFO for every thread of the process
      (the middleware's included; threads made later inherit it);
    - ``lock_memory``: ``mlockall`` of current and future pages (no page faults in
      the loop), only where the limit on locked memory allows the whole process;
    - ``gc_control``: the objects built at start-up frozen out of the collector
      (``gc.freeze``), automatic collection off, and the young generations collected
      by :meth:`collect` (a timer of the node calls it between callbacks, every
      ``GC_PERIOD_S``; the oldest generation every ``GC_FULL_EVERY`` calls).

    Where the system does not permit a part, :meth:`apply` returns a one-line warning
    for it and carries on: never a failure.
    """

    GC_PERIOD_S = 0.1
    GC_FULL_EVERY = 100

    def __init__(self, priority=0, lock_memory=False, gc_control=True):
        self.priority = int(priority)
        self.lock_memory = bool(lock_memory)
        self.gc_control = bool(gc_control)
        self.applied = []
        self._calls = 0

    def apply(self):
        """Apply what was asked for; returns the warnings (strings) of what was not permitted."""
        warnings = []
        if self.priority > 0:
            warnings += self._set_priority()
        if self.lock_memory:
            warnings += self._lock_memory()
        if self.gc_control:
            gc.collect()
            gc.freeze()
            gc.disable()
            self.applied.append('gc frozen after start-up, collected between callbacks')
        return warnings

    def _set_priority(self):
        try:
            tids = [int(t) for t in os.listdir('/proc/self/task')]
        except OSError:
            tids = [0]
        try:
            for tid in tids:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
        except (PermissionError, OSError, AttributeError) as exc:
            reason = getattr(exc, 'strerror', None) or str(exc)
            return [f'SCHED_FIFO priority {self.priority} not permitted here ({reason}): normal '
                    'scheduling (run as root, or give the executable CAP_SYS_NICE, or raise '
                    'RLIMIT_RTPRIO)']
        self.applied.append(f'SCHED_FIFO priority {self.priority} on {len(tids)} threads')
        return []

    def _lock_memory(self):
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        if soft != resource.RLIM_INFINITY and os.geteuid() != 0:
            return [f'memory locking not permitted here (RLIMIT_MEMLOCK = {soft} bytes): pages '
                    'may fault in the loop (raise the limit, e.g. `ulimit -l unlimited`)']
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return [f'memory locking failed ({os.strerror(err)}): pages may fault in the loop']
        self.applied.append('memory locked (mlockall)')
        return []

    def undo(self):
        """Give the collector back its automatic mode (a process that goes on after the loop)."""
        if self.gc_control and 'gc frozen after start-up, collected between callbacks' in self.applied:
            gc.unfreeze()
            gc.enable()

    def collect(self):
        """The collector's work, between callbacks (a timer calls this)."""
        if not self.gc_control:
            return
        self._calls += 1
        gc.collect(2 if self._calls % self.GC_FULL_EVERY == 0 else 0)
