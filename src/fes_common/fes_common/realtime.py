"""The real-time loop's scheduling priority and idle latency (pure, no rclpy).

:func:`loop_priority` raises the calling thread (and the child processes it starts) above
batch work: real-time round robin where permitted (CAP_SYS_NICE, or root in a container that
allows it), else niceness -10, else unchanged with a note; the loop and bridge benchmarks run
in it. :func:`loop_children_priority` starts the loop's processes (plant, controller,
stimulator bridge, recorder, gait player, emulator: ``make demo`` and the system tests) at that
niceness and lets each enter real-time scheduling once it is set up (:func:`enter_loop_priority`,
called by ``fes_common.node_main.run_node_main``). :func:`low_latency_idle` keeps idle CPUs
from sleeping while the loop runs (the PM QoS request of real-time Linux practice, as
``cyclictest`` makes it).
"""

import contextlib
import os
import struct
import sys

# Niceness the loop's processes are started with (Linux: -20 highest .. 19 lowest). A wall-clock
# control loop competing with batch work on a small machine stalls for 100-400 ms at the default
# priority, and a stall in stance lets the knee collapse; ordinary real-time practice is to run
# the loop above batch work. Without the permission (CAP_SYS_NICE) the loop runs unchanged.
LOOP_NICENESS = -10
# Round-robin real-time priority (1-99, 0: none) tried first: on a machine whose cores are kept
# busy by other work even niceness -10 left 100 ms gaps in the plant's and the controller's
# timing; real-time scheduling is what control loops on Linux use. The kernel's real-time
# throttling keeps 5 % of the CPU for other work whatever the loop does.
LOOP_RT_PRIORITY = 10
# Priorities above the loop's. The stimulator bridge runs one above it: a command, a stop or a
# dead-man tick takes a CPU ahead of a solve, a plant step or a recorder callback, so what
# reaches the stimulator does not wait for the rest of the loop. At the loop's own priority a
# woken bridge waited behind the process on its CPU (round robin among equals): excitation
# written -> delivered command written 1.26 ms by the median of 7 loop benchmark runs
# (1.02-2.87, p90 1.36-3.47 ms), one above it 0.94 ms (0.79-1.02, p90 1.00-1.23 ms), and the
# whole loop 4.84 / 8.12 against 3.31 / 6.27 ms p50 / p99 by the median (interleaved, the AMD
# EPYC VM of 2026-12-25; README). Its work per command is half a millisecond.
BRIDGE_ABOVE_LOOP = 1
# A stimulator emulator answers ahead of the bridge, as a device with its own processor does.
EMULATOR_ABOVE_LOOP = BRIDGE_ABOVE_LOOP + 1


@contextlib.contextmanager
def loop_priority(niceness, rt_priority=0):
    """Start child processes inside the block at a raised priority.

    ``rt_priority`` > 0 tries round-robin real-time scheduling at that priority; otherwise, or
    when that is not permitted, ``niceness`` (None: unchanged). Linux keeps both per thread and
    a child inherits the forking thread's, so the calling thread is raised for the block and
    restored afterwards. Yields what was applied: 'realtime', 'nice' or None (no permission,
    with a note on stdout).
    """
    applied = None
    before_nice = os.getpriority(os.PRIO_PROCESS, 0)
    before_policy = os.sched_getscheduler(0)
    before_param = os.sched_getparam(0)
    if rt_priority and hasattr(os, 'SCHED_RR'):
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(int(rt_priority)))
            applied = 'realtime'
        except OSError:
            pass
    if applied is None and niceness is not None:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, int(niceness))
            applied = 'nice'
        except OSError as err:
            print(f'note: cannot raise the loop priority ({err}); running at the default '
                  'priority (a loaded machine may stall the loop)', flush=True)
    try:
        yield applied
    finally:
        if applied == 'realtime':
            os.sched_setscheduler(0, before_policy, before_param)
        elif applied == 'nice':
            os.setpriority(os.PRIO_PROCESS, 0, before_nice)


#: Environment variable by which :func:`loop_children_priority` asks the processes it starts
#: to enter real-time round robin scheduling at this priority once set up
#: (:func:`enter_loop_priority`).
LOOP_RT_PRIORITY_ENV = 'FES_LOOP_RT_PRIORITY'


def _realtime_permitted(rt_priority):
    """Return whether this thread may enter real-time round robin at ``rt_priority``."""
    if not hasattr(os, 'SCHED_RR'):
        return False
    before_policy, before_param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(int(rt_priority)))
    except OSError:
        return False
    os.sched_setscheduler(0, before_policy, before_param)
    return True


@contextlib.contextmanager
def loop_children_priority(niceness, rt_priority=0):
    """Start the loop's processes inside the block: set up at ``niceness``, then real-time.

    A process started at a real-time priority holds a CPU through its whole start (imports, a
    controller building its solver: seconds), and with the loop's processes starting together
    on 2 cores the kernel's own workers (SCHED_OTHER) get no CPU: the bytes of a pty (and of a
    USB serial port) wait in the tty layer. Measured here (2026-12-22, 6.18 kernel): a pty round
    trip between two real-time threads took up to 741 ms while two real-time busy processes
    ran, 1.4 ms without them; the stimulator bridge's device acks then time out (100 ms) and it
    faults (a system test failed so, at the start of the loop and once mid-start). So the
    children start at ``niceness`` (:func:`loop_priority` without ``rt_priority``) with
    ``FES_LOOP_RT_PRIORITY`` (:data:`LOOP_RT_PRIORITY_ENV`) in their environment when real-time
    scheduling is permitted here, and each enters it once set up (:func:`enter_loop_priority`).
    Yields what the children get: 'realtime', 'nice' or None.
    """
    realtime = bool(rt_priority) and _realtime_permitted(rt_priority)
    saved = os.environ.get(LOOP_RT_PRIORITY_ENV)
    if realtime:
        os.environ[LOOP_RT_PRIORITY_ENV] = str(int(rt_priority))
    else:
        os.environ.pop(LOOP_RT_PRIORITY_ENV, None)
    try:
        with loop_priority(niceness) as applied:
            yield 'realtime' if realtime else applied
    finally:
        if saved is None:
            os.environ.pop(LOOP_RT_PRIORITY_ENV, None)
        else:
            os.environ[LOOP_RT_PRIORITY_ENV] = saved


def asked_loop_priority(environ=None):
    """Return the real-time priority a parent asked the loop's processes to enter, or None.

    Reads :data:`LOOP_RT_PRIORITY_ENV` of ``environ`` (default: this process's environment),
    as set by :func:`loop_children_priority` or by hand (``FES_LOOP_RT_PRIORITY=10 ros2 launch
    ...``). None when it is unset or empty, and, with a note on stderr naming the value, when it
    is not a priority in 1..99.
    """
    environ = os.environ if environ is None else environ
    value = environ.get(LOOP_RT_PRIORITY_ENV, '')
    if not value:
        return None
    try:
        priority = int(value)
        if not 1 <= priority <= 99:
            raise ValueError
    except ValueError:
        print(f'note: {LOOP_RT_PRIORITY_ENV}={value!r} is not a priority in 1..99; ignored (no '
              'real-time priority asked)', file=sys.stderr, flush=True)
        return None
    return priority


def priority_above_loop(above_loop, environ=None):
    """Return the real-time priority ``above_loop`` above the loop's, or None.

    The loop's priority is the one asked (:func:`asked_loop_priority` of ``environ``) or, not
    asked, the real-time priority this process inherited (a benchmark starts the loop inside
    :func:`loop_priority`); None when neither. At most the highest round-robin priority. The
    stimulator bridge (:data:`BRIDGE_ABOVE_LOOP`, :func:`enter_loop_priority`) and the emulator
    (:data:`EMULATOR_ABOVE_LOOP`) take theirs from here.
    """
    priority = asked_loop_priority(environ)
    if priority is None:
        if os.sched_getscheduler(0) not in (os.SCHED_RR, os.SCHED_FIFO):
            return None
        priority = os.sched_getparam(0).sched_priority      # inherited
    return min(priority + int(above_loop), os.sched_get_priority_max(os.SCHED_RR))


def enter_loop_priority(environ=None, task_dir='/proc/self/task', above_loop=0):
    """Enter the real-time scheduling the parent asked for, on every thread of this process.

    Called by a loop process once it is set up (``run_node_main``; the emulator takes
    :data:`EMULATOR_ABOVE_LOOP` above the same :func:`asked_loop_priority`,
    ``fes_stimulator_bridge.emulator``): with :data:`LOOP_RT_PRIORITY_ENV` set, every thread of
    the process (the middleware's included; threads started later inherit it from their
    creator) enters real-time round robin at that priority plus ``above_loop`` (the stimulator
    bridge: :data:`BRIDGE_ABOVE_LOOP`), at most the highest. A process that inherited real-time
    scheduling instead (started by a benchmark inside :func:`loop_priority`) takes
    ``above_loop`` above the priority it runs at, or keeps it. Returns the priority entered, or
    None: not asked, or not possible (a note on stderr naming why; the process then runs on at
    its niceness).
    """
    priority = (priority_above_loop(above_loop, environ) if above_loop
                else asked_loop_priority(environ))
    if priority is None:
        return None
    try:
        tids = [int(name) for name in os.listdir(task_dir)]
    except OSError as err:
        print(f'note: cannot list the threads in {task_dir} ({err}); running at the default '
              'scheduling', file=sys.stderr, flush=True)
        return None
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
        except ProcessLookupError:
            continue          # the thread ended meanwhile
        except OSError as err:
            print(f'note: cannot enter real-time scheduling at priority {priority} ({err}); '
                  'running at the default scheduling', file=sys.stderr, flush=True)
            return None
    return priority


#: Linux's PM QoS device: while a process holds it open with a latency of 0 written, the
#: cpuidle governor keeps idle CPUs polling instead of halting, so a wake-up (the next leg
#: state, the next command) finds its CPU running (on the Intel Xeon VM of 2026-12-15 the same
#: MPC solves paced at 20 ms took 0.63 ms p50 with idle CPUs halting, 0.29 ms with this request
#: held, as back to back).
CPU_DMA_LATENCY_PATH = '/dev/cpu_dma_latency'
#: The cpuidle driver the request acts through. Without one ("none", or no cpuidle in the
#: kernel) the kernel's default idle halts an idle CPU whatever the request says: on the AMD
#: EPYC VM of 2026-12-25 (a Firecracker guest, driver "none") a thread ping-pong took 0.09 ms
#: and paced solves 1.19 ms p50 with the request held or not, against 0.02 ms with both vCPUs
#: kept busy.
CPUIDLE_DRIVER_PATH = '/sys/devices/system/cpu/cpuidle/current_driver'


def cpuidle_driver(path=CPUIDLE_DRIVER_PATH):
    """Return the name of the cpuidle driver, or None when there is none (or no cpuidle)."""
    try:
        with open(path) as f:
            name = f.read().strip()
    except OSError:
        return None
    return None if name in ('', 'none') else name


@contextlib.contextmanager
def low_latency_idle(path=CPU_DMA_LATENCY_PATH, driver_path=CPUIDLE_DRIVER_PATH):
    """Hold a PM QoS request of zero wake-up latency for the block, where it takes effect.

    The request is the system's for as long as the block runs (the idle CPUs poll: more power,
    and on a VM host CPU time, for a loop that wakes every few milliseconds). Yields True when
    it is held; False with a note on stdout when the device is missing or not writable (it is
    root's only), or when the kernel has no cpuidle driver for the request to act through (the
    idle CPUs halt anyway; the request is then not taken).
    """
    fd = None
    driver = cpuidle_driver(driver_path)
    if driver is None:
        print(f'note: no cpuidle driver ({driver_path}: none or missing): idle CPUs halt '
              f'whatever {path} asks, so it is not held; the wake-ups of the loop are slower '
              '(a lab PC: docs/lab_setup.md, "Idle CPUs that do not sleep")', flush=True)
    else:
        try:
            fd = os.open(path, os.O_WRONLY)
            os.write(fd, struct.pack('i', 0))
        except OSError as err:
            if fd is not None:
                os.close(fd)
                fd = None
            print(f'note: cannot hold {path} at 0 ({err}); idle CPUs may sleep between the '
                  'control steps (slower wake-ups of the loop)', flush=True)
    try:
        yield fd is not None
    finally:
        if fd is not None:
            os.close(fd)
