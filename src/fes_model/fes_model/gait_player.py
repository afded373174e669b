"""The gait reference player: a gait bag published with the preview window the loop needs.

``gait_player [--ros-args -p bag:=DIR -p preview_horizon_s:=0.6 -p preview_step_s:=0.02 ...]``
publishes fes_msgs/GaitReference on ``fes_common.topics.GAIT_REFERENCE`` with
``fes_common.qos.REFERENCE_QOS`` at the bag's sample rate, each message carrying the current
sample and the preview window that follows it (:func:`fes_model.gait_reference.preview_window`);
plant and controller read it back with :class:`fes_model.preview.GaitPreviewBuffer`. With
``exit_at_end`` (default) it plays once and exits 0; bad input (no bag, a bag without the gait
topic, a parameter out of range) exits 1.

Layers: the trajectory and its windows are pure (:mod:`fes_model.gait_reference`); the timing
loop and the shared main are the bag player's (:mod:`fes_bags.player`); this module is the
thin node and ``main()``.
"""

import sys
import time

from fes_bags.bag_io import BagError
from fes_bags.player import declare_and_get, run_play_main, TimingStats, wait_until
from fes_bags.reference_gait import default_gait_bag
from fes_common import topics as names
from fes_common.node_main import split_ros_args
from fes_common.qos import REFERENCE_QOS
from fes_common.testing import wait_until as wait_until_true
from fes_msgs.msg import GaitReference, GaitSample
import numpy as np
import rclpy
from rclpy.node import Node

from fes_model.gait_reference import (cycle_samples, cycle_window, load_reference_gait,
                                      PREVIEW_FIELDS, preview_window)

#: The player sleeps until each sample's time without the bag player's final busy wait: its
#: stamps are the scheduled instants (consumers interpolate the preview at their own), so
#: sub-millisecond timing buys nothing, while a 2 ms spin before every 10 ms sample took a
#: fifth of a core from the real-time loop (the player runs at its priority) on 2 cores, s.
SPIN_S = 0.0


class GaitPlayerNode(Node):
    """Publish the gait reference with its preview window at the trajectory's rate.

    Parameters
    ----------
    params : list of rclpy.parameter.Parameter, optional
        Parameter overrides (the ROS command line's ``-p`` values come on top).

    Raises
    ------
    BagError
        If a parameter is out of range or the gait bag cannot be read.
    """

    def __init__(self, params=None):
        super().__init__('gait_player', parameter_overrides=params or [])
        bag = declare_and_get(self, 'bag', '', 'Gait bag directory (empty: shipped reference)')
        self.horizon_s = declare_and_get(self, 'preview_horizon_s', 0.6,
                                         'Preview window length, s (0-5)')
        self.step_s = declare_and_get(self, 'preview_step_s', 0.02,
                                      'Preview sample spacing, s (0.001-1)')
        self.rate = declare_and_get(self, 'rate', 1.0, 'Playback speed factor (0.01-100)')
        self.loop = declare_and_get(self, 'loop', False,
                                    'Play the recording up to its last heel strike, then repeat '
                                    'its whole gait cycles (first to last heel strike)')
        self.exit_at_end = declare_and_get(self, 'exit_at_end', True,
                                           'Exit 0 after one pass (ignored with loop)')
        self.wait_s = declare_and_get(self, 'wait_for_subscribers_s', 0.0,
                                      'Wait up to this long for a subscriber, s')
        self.wait_for_nodes = [n.strip('/') for n in declare_and_get(
            self, 'wait_for_nodes', [''],
            'Nodes whose subscription is awaited (wait_for_subscribers_s): name (to the gait '
            'topic) or name:/topic; empty: any subscriber') if n]
        self.topic = declare_and_get(self, 'topic', names.GAIT_REFERENCE, 'Output topic')
        self.lead_in_s = declare_and_get(self, 'lead_in_s', 0.0,
                                         'Send the first window this long before its stamp, s '
                                         '(0-5; the trial starts at the stamp)')
        if not 0.0 <= self.horizon_s <= 5.0:
            raise BagError(f'preview_horizon_s {self.horizon_s} outside 0-5 s')
        if not 0.001 <= self.step_s <= 1.0:
            raise BagError(f'preview_step_s {self.step_s} outside 0.001-1 s')
        if not 0.01 <= self.rate <= 100.0:
            raise BagError(f'rate {self.rate} outside 0.01-100')
        if not 0.0 <= self.lead_in_s <= 5.0:
            raise BagError(f'lead_in_s {self.lead_in_s} outside 0-5 s')
        try:
            self.traj = load_reference_gait(bag or default_gait_bag())
        except FileNotFoundError as err:
            raise BagError(str(err)) from err
        self.fields = PREVIEW_FIELDS
        self.sample_cls = GaitSample
        self.msg_cls = GaitReference
        self.pub = self.create_publisher(GaitReference, self.topic, REFERENCE_QOS)
        self.stats = TimingStats()

    def build(self, t_s):
        """Return the GaitReference message for trajectory time ``t_s`` (its stamp: now)."""
        window = preview_window(self.traj, t_s, self.horizon_s, self.step_s,
                                periodic=self.loop)
        msg = self.msg_cls()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'world'
        msg.preview_step_s = float(self.step_s)
        msg.hip_angle_max_rad = self.traj.hip_angle_max_rad
        msg.knee_angle_max_rad = self.traj.knee_angle_max_rad
        samples = []
        for k in range(len(window['time_from_stamp_s'])):
            sample = self.sample_cls()
            for name in self.fields:
                value = window[name][k]
                if name == 'in_stance':
                    value = bool(value)
                elif name == 'events':
                    value = int(value)
                else:
                    value = float(value)
                setattr(sample, name, value)
            samples.append(sample)
        msg.sample = samples
        return msg

    def missing_subscribers(self):
        """Return the awaited nodes not subscribed yet ('a subscriber' when none is named).

        An entry ``node`` waits for ``node``'s subscription to the gait topic, ``node:/topic``
        for its subscription to ``/topic`` (the stimulator bridge's to the excitations).
        """
        if not self.wait_for_nodes:
            return [] if self.pub.get_subscription_count() > 0 else ['a subscriber']
        missing = []
        for entry in self.wait_for_nodes:
            name, _, topic = entry.partition(':')
            present = {i.node_name for i in self.get_subscriptions_info_by_topic(
                topic or self.topic)}
            if name.split('/')[-1] not in present:
                missing.append(entry)
        return missing

    def wait_for_subscribers(self, timeout_s):
        """Wait up to ``timeout_s`` until the awaited nodes subscribe; True when they did."""
        if self.wait_for_nodes:
            self.get_logger().info(f'waiting for {", ".join(self.wait_for_nodes)} to subscribe '
                                   f'to {self.topic} (up to {timeout_s:.0f} s)')
        return wait_until_true(lambda: not self.missing_subscribers(), timeout_s, self)

    def schedule(self):
        """Yield ``(gait time, playback time from the start)`` of every sample to play, s.

        Once through the recording; with ``loop`` the recording up to its last heel strike,
        then its whole cycles (first to last heel strike, :func:`cycle_window`) again and
        again: the samples before the first heel strike are the lead-in, played once, so the
        loop starts in swing as the recording does, not at a loading response with the muscles
        at rest (which a controller started cold there cannot hold: the knee collapses).
        """
        t = self.traj.time_s
        if not self.loop:
            for ts in t:
                yield float(ts), float(ts - t[0])
            return
        _, period = cycle_window(self.traj)
        lead, cycle = cycle_samples(self.traj)
        for ts in t[np.concatenate([lead, cycle])]:
            yield float(ts), float(ts - t[0])
        repeat = 1
        while True:
            for ts in t[cycle]:
                yield float(ts), float(ts + repeat * period - t[0])
            repeat += 1

    def play(self, should_stop=lambda: False):
        """Publish the gait at its rate until its end (or ``should_stop()``); return the count."""
        if self.wait_s > 0 and not self.wait_for_subscribers(self.wait_s):
            self.get_logger().warning(f'{self.missing_subscribers()} not subscribed to '
                                      f'{self.topic} after {self.wait_s:.0f} s; playing anyway')
        t = self.traj.time_s
        self.get_logger().info(f'playing {len(t)} samples ({t[-1] - t[0]:.2f} s of gait) on '
                               f'{self.topic}{", looped" if self.loop else ""}')
        count = 0
        start = time.perf_counter() + self.lead_in_s
        # Stamps are the scheduled time of sample[0] on the node's clock, not the time the
        # publish happened to run: a late publish (loaded machine) still says which instant
        # its window starts at, and consumers interpolate the preview at their own instants
        # (fes_model.preview).
        clock_start_ns = self.get_clock().now().nanoseconds + int(self.lead_in_s * 1e9)
        if self.lead_in_s > 0.0:
            # The first window ahead of its time: the trial starts at its stamp, and the
            # controller can prepare its first command while the leg is still held.
            msg = self.build(t[0])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(clock_start_ns, 10**9)
            self.pub.publish(msg)
        for ts, offset_s in self.schedule():
            target = start + offset_s / self.rate
            msg = self.build(ts)
            wait_until(target, spin_s=SPIN_S)
            if should_stop():
                return count
            stamp_ns = clock_start_ns + int(round((target - start) * 1e9))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
            self.stats.lateness_s.append(time.perf_counter() - target)
            self.pub.publish(msg)
            count += 1
        if not self.exit_at_end:
            while not should_stop():
                rclpy.spin_once(self, timeout_sec=0.1)
        return count


GAIT_PLAYER_USAGE = """usage: gait_player [--help] [--ros-args -p NAME:=VALUE ...]

Publish a gait bag as fes_msgs/GaitReference with the preview window the controller needs.

ROS parameters (-p NAME:=VALUE):
  bag                     gait bag directory (default: the shipped bags/reference_gait)
  preview_horizon_s       preview window length, s (default 0.6)
  preview_step_s          preview sample spacing, s (default 0.02)
  rate                    playback speed factor (default 1.0)
  loop                    play the recording up to its last heel strike, then repeat its whole
                          gait cycles from the first heel strike (default false)
  exit_at_end             exit 0 after one pass (default true; ignored with loop)
  wait_for_subscribers_s  wait up to this long for a subscriber, s (default 0)
  wait_for_nodes          nodes whose subscription is awaited, e.g. [plant, controller,
                          stimulator_bridge:/fes/excitation] (default []: any subscriber)
  lead_in_s               send the first window this long before its stamp, s (default 0)
  topic                   output topic (default /fes/gait_reference)
"""


def main(args=None):
    """Console script ``gait_player``."""
    argv = sys.argv if args is None else args
    if any(a in ('-h', '--help') for a in split_ros_args(argv)[0]):
        print(GAIT_PLAYER_USAGE, end='')
        return 0
    return run_play_main(GaitPlayerNode, argv, 'gait_player')


if __name__ == '__main__':
    sys.exit(main())
