"""The real-time loop's scheduling priority and idle latency (pure, no rclpy).

:func:`loop_priority` starts the loop's processes (plant, controller, stimulator bridge, the
benchmarks standing in for them) above batch work: real-time round robin where permitted
(CAP_SYS_NICE, or root in a container that allows it), else niceness -10, else unchanged with a
note. :func:`low_latency_idle` keeps idle CPUs from sleeping while the loop runs (the PM QoS
request of real-time Linux practice, as ``cyclictest`` makes it). Both are used by ``make demo``
(:mod:`fes_bringup.demo`), the loop and bridge benchmarks.
"""

import contextlib
import os
import struct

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


#: Linux's PM QoS device: while a process holds it open with a latency of 0 written, idle CPUs
#: poll instead of halting, so a wake-up (the next leg state, the next command) finds its CPU
#: running (on this 2-core VM the same MPC solves paced at 20 ms took 0.63 ms p50 with idle
#: CPUs halting, 0.29 ms with this request held, as back to back).
CPU_DMA_LATENCY_PATH = '/dev/cpu_dma_latency'


@contextlib.contextmanager
def low_latency_idle(path=CPU_DMA_LATENCY_PATH):
    """Hold a PM QoS request of zero wake-up latency for the block, where permitted.

    The request is the system's for as long as the block runs (the idle CPUs poll: more power,
    and on a VM host CPU time, for a loop that wakes every few milliseconds). Yields True when
    it is held, False with a note on stdout when the device is missing or not writable (it is
    root's only).
    """
    fd = None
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
