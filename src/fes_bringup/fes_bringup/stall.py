"""A controller stall in the closed loop (SIGSTOP, SIGCONT): the stall tests, ``make bench``.

:func:`run_with_stall` runs the loop as ``make demo`` does (separate processes, the bridge on its
mock device) on a gait bag and stops the controller with SIGSTOP at a set instant of the trial
for a set time (tests/test_stall.py; the benchmark figures ``no_stall_rms_knee_deg`` and
``stall_300ms_rms_knee_deg``).
"""

import os
import signal
import threading
import time

from fes_bags.bag_io import BagReader, BagWriter
from fes_bags.reference_gait import default_gait_bag
from fes_common import qos, topics
from fes_msgs.msg import GaitReference
import rclpy

from fes_bringup.demo import ClosedLoopRun
from fes_bringup.report import make_report
from fes_bringup.run_data import load_run

SUBJECT = 'able_bodied'
#: The stall runs play the first 1.6 s of the real gait (one stance and most of a swing).
SHORT_GAIT_S = 1.6
#: Trial time at which a stall of that length starts, in the first stance (0.18-0.98 s).
#: Offline (test_controller_offline) the plan bridges a 150 ms stall from anywhere in
#: 0.18-0.34 s and a 300 ms one from 0.18-0.26 s within 1 deg; a 300 ms stall from 0.4 s on
#: collapses the knee with or without the plan (open loop through mid-stance).
STALL_AT_S = {0.15: 0.26, 0.3: 0.22, 1.0: 0.30}


def write_short_gait(out, seconds=SHORT_GAIT_S):
    """Write the first ``seconds`` of the reference gait as a bag at ``out``; return ``out``."""
    source = BagReader(default_gait_bag())
    writer = BagWriter(out)
    info = source.topics[topics.GAIT_REFERENCE]
    writer.add_topic(topics.GAIT_REFERENCE, info.type, schema_text=info.schema_text)
    t0 = None
    for raw in source.messages([topics.GAIT_REFERENCE]):
        t0 = raw.log_time_ns if t0 is None else t0
        if raw.log_time_ns - t0 > seconds * 1e9:
            break
        writer.write(raw.topic, raw.data, raw.log_time_ns)
    writer.close()
    return out


class Stall:
    """SIGSTOP the controller at trial time ``at_s`` for ``stall_s``, from a thread."""

    def __init__(self, run, probe, stall_s, at_s):
        self.run, self.probe, self.stall_s, self.at_s = run, probe, stall_s, at_s
        self.trial_start = None
        self.stopped_wall = self.continued_wall = None
        self._thread = None
        self._sub = probe.create_subscription(GaitReference, topics.GAIT_REFERENCE,
                                              self._on_ref, qos.REFERENCE_QOS)

    def _on_ref(self, msg):
        if self.trial_start is None:
            self.trial_start = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def on_tick(self, _elapsed_s):
        """Learn the trial's start from the first gait window, then start the stall thread."""
        rclpy.spin_once(self.probe, timeout_sec=0.0)
        if self.trial_start is not None and self._thread is None:
            self._thread = threading.Thread(target=self._stall, daemon=True)
            self._thread.start()

    def _stall(self):
        pid = next(p for p in self.run.group.processes if p.name == 'controller').popen.pid
        time.sleep(max(0.0, self.trial_start + self.at_s - time.time()))
        os.kill(pid, signal.SIGSTOP)
        try:
            self.stopped_wall = time.time()
            time.sleep(self.stall_s)
        finally:
            self.continued_wall = time.time()  # before: the controller may answer at once
            os.kill(pid, signal.SIGCONT)

    def join(self):
        """Wait for the stall thread (the controller is continued in any case).

        The probe's subscription goes too: a probe reused for the next stall would otherwise
        hand that run's first window to this one's first (one callback per ``spin_once``),
        and the next stall learned its trial's start ever later (0.44-1.27 s instead of
        0.22 s by the fifth run of one probe).
        """
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.probe.destroy_subscription(self._sub)


def run_with_stall(run_dir, gait_bag, probe, stall_s=None, at_s=0.0):
    """Run the loop once (stalled ``stall_s`` from trial time ``at_s``).

    Returns
    -------
    tuple
        (RunData, report summary, (stop, continue) times of the stall on the run's time base
        or None).
    """
    name = 'no_stall' if stall_s is None else f'stall_{int(stall_s * 1e3)}ms'
    # The gait player waits for the probe too: the stall is timed from the first window's stamp
    # (the trial start), and a probe that matched the player late took a later window's
    # (a 300 ms stall meant for 0.22 s came at 0.91 s, after the stance, in a suite run).
    run = ClosedLoopRun(SUBJECT, run_dir / name, gait_bag, probe,
                        player_waits_for=() if stall_s is None else (probe.get_name(),))
    stall = None if stall_s is None else Stall(run, probe, stall_s, at_s)
    try:
        run.start()
        run.play(None if stall is None else stall.on_tick)
    finally:
        if stall is not None:
            stall.join()
        run.stop()
    data = load_run(run.bag_dir)
    summary = make_report(run.bag_dir, run_dir / name / 'report', SUBJECT)
    times = None
    if stall is not None:
        if stall.continued_wall is None:
            raise RuntimeError('the controller was never stalled')
        times = tuple((wall * 1e9 - data.t0_ns) * 1e-9
                      for wall in (stall.stopped_wall, stall.continued_wall))
    return data, summary, times
