"""Start and stop helpers for the ``main()`` of the suite's executables.

- :func:`split_ros_args` separates a program's own options from the ``--ros-args`` part that
  goes to ``rclpy.init``.
- :func:`init_with_stop_request` initialises rclpy without its signal handlers and records
  the stop signals (:data:`STOP_SIGNALS`: SIGINT, SIGTERM, SIGHUP, SIGQUIT) in a
  :class:`StopRequest`, so a program's own loop ends cleanly (a bag closed, a stop sent to a
  device) instead of rclpy shutting the context down under it; :func:`ignore_stop_signals`
  once its shutdown is complete.
- :func:`run_node_main` is the whole ``main()`` of every node of the suite (plant,
  controller, stimulator bridge, gait player, player, recorder, live view) built on those two:
  make the node, enter the real-time scheduling its parent asked for
  (:func:`fes_common.realtime.enter_loop_priority`), run it until a stop signal, shut it down
  to its end, exit 0, however many
  SIGINT/SIGTERM arrive (Ctrl-C under ``ros2 launch`` delivers two: the terminal's process
  group signal and the one launch forwards).
- :func:`use_sim_time_change_refused` for a node whose timing is fixed at start: the answer
  of its parameter callback to a ``use_sim_time`` change (rclpy cannot make it read-only).
"""

import gc
import signal
import sys

from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from fes_common.realtime import enter_loop_priority


def split_ros_args(argv):
    """Split ``argv`` into (our options, argv for rclpy.init starting at ``--ros-args``).

    Bare ``a:=b`` words stay ours (``--remap`` values), so rcl does not take them as
    deprecated global remappings.
    """
    argv = list(argv)
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[1:i], argv[:1] + argv[i:]
    return argv[1:], argv[:1]


class StopRequest:
    """Signal handler that only records the request (``signal``: the first one's number or None).

    Later signals are recorded too (``count``) but change nothing: the program's own shutdown
    (a bag closed, a stimulator stopped) runs to its end however many arrive.
    """

    def __init__(self):
        self.signal = None
        self.count = 0
        # While true, the first signal also raises KeyboardInterrupt (a node still being built,
        # with nothing to shut down yet, ends at once instead of finishing a long build).
        self.interrupt = False

    def __call__(self, signum, _frame):
        """Record the signal (the signal handler)."""
        if self.signal is None:
            self.signal = signum
        self.count += 1
        if self.interrupt and self.count == 1:
            self.interrupt = False
            raise KeyboardInterrupt

    @property
    def requested(self):
        """True once one of the stop signals arrived."""
        return self.signal is not None


#: Signals that end a program of the suite cleanly: Ctrl-C, kill, a closed terminal or SSH
#: session (SIGHUP) and Ctrl-\ (SIGQUIT).
STOP_SIGNALS = ('SIGINT', 'SIGTERM', 'SIGHUP', 'SIGQUIT')


def _race_report_filtered(previous_hook):
    """Return an unraisable hook that drops the interpreter's report of an ignored signal."""
    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, OSError) and 'ignored due to race condition' in str(exc):
            return          # a stop signal that arrived while the handlers were swapped
        previous_hook(unraisable)
    return hook


def ignore_stop_signals():
    """Ignore the stop signals from now on (a program whose shutdown is complete, exiting).

    ``SIG_IGN``, which the interpreter keeps through its own finalisation (a Python handler
    would be reset to the default action there, and a late SIGTERM would then kill the
    process). A signal that arrives while the handlers are swapped has already been recorded
    by the interpreter, which then reports ``OSError: Signal 2 ignored due to race condition``
    as an unraisable error with a traceback (seen with 20 signals 1 ms apart): that report
    alone is dropped.
    """
    sys.unraisablehook = _race_report_filtered(sys.unraisablehook)
    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)


def init_with_stop_request(ros_args):
    """Initialise rclpy without its signal handlers; the stop signals set the returned request.

    SIGINT, SIGTERM, SIGHUP and SIGQUIT (:data:`STOP_SIGNALS`) only record the request, so the
    program's own loop ends cleanly (a bag closed, a stop sent) instead of rclpy shutting the
    context down under it, and a second signal during that shutdown interrupts nothing.
    """
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), stop)
    return stop


def spin_until_stopped(node, stop, period_s=0.05, executor_type=SingleThreadedExecutor):
    """Spin ``node`` with a single-threaded executor until ``stop`` is requested.

    The default ``run`` of :func:`run_node_main`; ``period_s`` bounds how long a stop signal
    waits for the loop to notice it, s.
    """
    executor = executor_type()
    executor.add_node(node)
    try:
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=period_s)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)


def spin_events_until_stopped(node, stop, period_s=0.05):
    """Spin ``node`` with rclpy's EventsExecutor until ``stop`` is requested.

    The ``run`` of the real-time loop's nodes (plant, controller, stimulator bridge): the
    events executor queues the middleware's events in C++ and calls each callback without the
    single-threaded executor's wait-set rebuild on every wake (rclpy.experimental in Jazzy:
    timers on the steady clock, subscriptions, services and the bridge's lifecycle pass their
    tests on it).
    """
    spin_until_stopped(node, stop, period_s, EventsExecutor)


def run_node_main(label, make_node, ros_args, *, run=spin_until_stopped, finish=None,
                  errors=(), interruptible_start=True, freeze_gc=False, realtime=True,
                  priority_above_loop=0):
    """Run one node as a program's ``main()``: build, run until stopped, shut down; exit code.

    rclpy is initialised without its signal handlers (:func:`init_with_stop_request`): SIGINT,
    SIGTERM, SIGHUP and SIGQUIT only record the stop request, the ``run`` loop ends, then
    ``finish(node)`` (a bag closed, a stop sent to the stimulator), ``destroy_node`` and the rclpy
    shutdown run to their end whatever else arrives, and the stop signals are ignored once that
    is complete, so the interpreter's own finalisation cannot die of a late SIGINT (exit -2).
    The exit code is 0 for a stop signal, however many.

    Parameters
    ----------
    label : str
        Program name for messages (``plant: error: ...``).
    make_node : callable
        ``make_node()`` returns the node.
    ros_args : list of str or None
        Arguments for ``rclpy.init`` (``argv[0]`` and the ``--ros-args`` part).
    run : callable
        ``run(node, stop)`` runs the node until ``stop.requested`` (a :class:`StopRequest`) or
        its own end; default :func:`spin_until_stopped`.
    finish : callable, optional
        ``finish(node, stop)`` before ``destroy_node``, also after an error.
    errors : sequence of (exception types, int)
        Expected failures (bad parameters, a bad bag) and their exit codes: the message is
        printed as ``<label>: error: <message>`` on stderr, without a traceback (with the
        exception's type when it was caught as ``Exception``). Anything else propagates (a
        traceback, exit 1) after the same shutdown.
    interruptible_start : bool
        True: a stop signal while ``make_node()`` runs ends it at once (nothing to shut down
        yet; a controller compiling its solver would otherwise finish first). False for a node
        whose start must not be cut short (the stimulator bridge opening its device).
    freeze_gc : bool
        True: move everything built with the node out of the cyclic garbage collector
        (``gc.freeze``). For the real-time nodes: models, solvers and compiled functions are
        ~50 000 objects, and a full collection of them took 13 ms idle (more under load), a
        pause in the middle of the control loop.
    realtime : bool
        True: once the node is built, enter the real-time scheduling the parent asked for
        (``FES_LOOP_RT_PRIORITY``, :func:`fes_common.realtime.enter_loop_priority`). False for
        a program outside the loop (the live view).
    priority_above_loop : int
        Real-time priorities above the loop's that this process takes (the stimulator bridge:
        :data:`fes_common.realtime.BRIDGE_ABOVE_LOOP`).

    Returns
    -------
    int
        The exit code.
    """
    stop = init_with_stop_request(ros_args)
    node = None
    code = 0
    try:
        stop.interrupt = interruptible_start
        node = make_node()
        stop.interrupt = False
        if freeze_gc:
            gc.collect()
            gc.freeze()
        # Set up: now the real-time scheduling a parent asked for (FES_LOOP_RT_PRIORITY,
        # fes_common.realtime.loop_children_priority), not during the start's imports and builds.
        if realtime:
            enter_loop_priority(above_loop=priority_above_loop)
        run(node, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except tuple(t for types, _ in errors for t in _as_tuple(types)) as exc:
        code = next(c for types, c in errors if isinstance(exc, _as_tuple(types)))
        # An expected failure speaks for itself; one caught only as Exception names its type.
        expected = any(t is not Exception and isinstance(exc, t)
                       for types, _ in errors for t in _as_tuple(types))
        text = str(exc) if expected else f'{type(exc).__name__}: {exc}'
        print(f'{label}: error: {text}', file=sys.stderr, flush=True)
    finally:
        stop.interrupt = False
        try:
            if node is not None:
                if finish is not None:
                    finish(node, stop)
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
            ignore_stop_signals()
    return code


def _as_tuple(types):
    return types if isinstance(types, tuple) else (types,)


def use_sim_time_change_refused(node, params, why):
    """Return a refusal when ``params`` change ``use_sim_time`` of ``node``, else None.

    For the ``add_on_set_parameters_callback`` of a node whose time source is fixed at start
    (rclpy declares ``use_sim_time`` itself, settable). ``why`` completes the reason, e.g.
    ``'its timers run on the steady clock'``; the reason names the way out (a restart).
    """
    current = node.get_parameter('use_sim_time').value
    for param in params:
        if param.name == 'use_sim_time' and bool(param.value) != bool(current):
            return SetParametersResult(
                successful=False,
                reason=f'use_sim_time cannot change while {node.get_name()} runs ({why}); '
                       f'restart the node with -p use_sim_time:={str(not current).lower()}')
    return None
