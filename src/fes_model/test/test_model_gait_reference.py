"""The gait reference: a gait bag as a trajectory, its preview windows, the gait player node."""

import subprocess

from fes_bags import gait_convert
from fes_bags.bag_io import BagError
from fes_bags.reference_gait import default_gait_bag
from fes_common import topics
from fes_common.qos import REFERENCE_QOS
from fes_common.testing import child_env, executable_path, play_to_end, private_ros_domain
from fes_msgs.msg import GaitReference
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile

from fes_model.gait_player import GaitPlayerNode
from fes_model.gait_reference import cycle_window, load_reference_gait, preview_window
from rclpy.parameter import Parameter


@pytest.fixture(scope='module')
def gait():
    """The gait computed from the source data by the conversion (no bag in between)."""
    return gait_convert.compute_gait(gait_convert.load_raw(gait_convert.find_source_file()))


@pytest.fixture(scope='module')
def ros_domain():
    """A private ROS_DOMAIN_ID and an initialised rclpy for the node test."""
    with private_ros_domain():
        yield


def test_load_reference_gait_equals_conversion(gait):
    traj = load_reference_gait()
    np.testing.assert_allclose(traj.time_s, gait['time_s'], atol=1e-9)
    for name in traj.array_names()[1:]:
        np.testing.assert_allclose(getattr(traj, name), gait[name], rtol=0, atol=1e-12,
                                   err_msg=name)
    assert traj.hip_angle_max_rad == pytest.approx(np.max(np.abs(gait['hip_angle_rad'])))
    assert traj.metadata['licence'] == 'Apache-2.0'
    # resampling to the paper's 20 ms control step keeps the trajectory
    coarse = traj.resample(0.02)
    np.testing.assert_allclose(coarse.knee_angle_rad, traj.knee_angle_rad[::2], atol=1e-12)


def test_load_reference_gait_bad_input(tmp_path):
    empty = tmp_path / 'nobag'
    empty.mkdir()
    with pytest.raises(BagError, match='metadata.yaml is missing'):
        load_reference_gait(empty)
    with pytest.raises(BagError, match='/fes/nothing'):
        load_reference_gait(default_gait_bag(), topic='/fes/nothing')
    with pytest.raises(BagError, match='does not exist'):
        load_reference_gait(tmp_path / 'absent')


def test_preview_window_samples_and_events():
    traj = load_reference_gait()
    window = preview_window(traj, 0.5, 0.6, 0.02)
    assert len(window['time_from_stamp_s']) == 31
    np.testing.assert_allclose(window['time_from_stamp_s'], 0.02 * np.arange(31))
    np.testing.assert_allclose(window['hip_angle_rad'],
                               np.interp(0.5 + 0.02 * np.arange(31), traj.time_s,
                                         traj.hip_angle_rad))
    # every event of the trajectory inside the window is reported once, at a coarser step too
    t_events = traj.time_s[traj.events > 0]
    coarse = preview_window(traj, 0.0, traj.duration_s, 0.05)
    assert np.count_nonzero(coarse['events']) == len(t_events)
    assert sorted(coarse['events'][coarse['events'] > 0]) == sorted(traj.events[traj.events > 0])
    # periodic: wraps over the whole cycles (first to last heel strike)
    strikes = traj.time_s[traj.events == 1]
    periodic = preview_window(traj, strikes[-1] - 0.1, 0.2, 0.1, periodic=True)
    assert periodic['hip_angle_rad'][2] == pytest.approx(
        np.interp(strikes[0] + 0.1, traj.time_s, traj.hip_angle_rad))
    with pytest.raises(ValueError, match='step'):
        preview_window(traj, 0.0, 0.6, 0.0)


def test_periodic_preview_plays_the_lead_in_once_and_wraps_after_the_last_heel_strike():
    traj = load_reference_gait()
    start, period = cycle_window(traj)
    assert start > 0.1  # the recording starts in swing, before its first heel strike
    # Within the recording (the lead-in included) a periodic window is the recording itself.
    first = preview_window(traj, 0.0, 0.6, 0.01, periodic=True)
    np.testing.assert_array_equal(first['grf_y_n'],
                                  preview_window(traj, 0.0, 0.6, 0.01)['grf_y_n'])
    np.testing.assert_allclose(first['knee_angle_rad'],
                               np.interp(0.01 * np.arange(61), traj.time_s, traj.knee_angle_rad))
    # Beyond the last heel strike it continues from the first one, not from the lead-in.
    end = start + period
    window = preview_window(traj, end - 0.05, 0.1, 0.01, periodic=True)
    np.testing.assert_allclose(window['knee_angle_rad'][5:], np.interp(
        start + 0.01 * np.arange(6), traj.time_s, traj.knee_angle_rad), atol=1e-12)


def test_looped_player_schedule_starts_with_the_recording_then_repeats_whole_cycles(ros_domain):
    node = GaitPlayerNode([Parameter('loop', value=True)])
    try:
        traj = node.traj
        start, period = cycle_window(traj)
        n_lead = int(np.count_nonzero(traj.time_s < start - 1e-9))
        n_cycle = int(np.count_nonzero((traj.time_s >= start - 1e-9)
                                       & (traj.time_s < start + period - 1e-9)))
        played = []
        for item in node.schedule():
            played.append(item)
            if len(played) == n_lead + 3 * n_cycle + 1:
                break
        gait_s, playback_s = np.array(played).T
    finally:
        node.destroy_node()
    # The first pass is the recording from its first sample (in swing, as make demo starts the
    # leg), up to its last heel strike; then the cycles from the first heel strike, again and
    # again, with the playback clock running on evenly.
    np.testing.assert_allclose(gait_s[:n_lead + n_cycle], traj.time_s[:n_lead + n_cycle])
    for repeat in (1, 2):
        first = n_lead + repeat * n_cycle
        assert gait_s[first] == pytest.approx(start)
        np.testing.assert_allclose(gait_s[first:first + n_cycle], gait_s[n_lead:n_lead + n_cycle])
    np.testing.assert_allclose(np.diff(playback_s), traj.time_s[1] - traj.time_s[0])
    assert playback_s[0] == 0.0
    # Without loop: once through, the same samples as the recording.
    once = GaitPlayerNode()
    try:
        np.testing.assert_allclose([ts for ts, _ in once.schedule()], traj.time_s)
    finally:
        once.destroy_node()


def test_gait_player_publishes_preview_once_and_exits(ros_domain):
    traj = load_reference_gait()
    node = rclpy.create_node('gait_listener')
    got = []
    # The reference's QoS keeps the newest window only; this listener keeps them all (a
    # reader's depth is its own): with depth 1 a listener slow under load lost them (270 of
    # 301 arrived in one whole-suite run).
    listener_qos = QoSProfile(history=REFERENCE_QOS.history, depth=1000,
                              reliability=REFERENCE_QOS.reliability,
                              durability=REFERENCE_QOS.durability)
    node.create_subscription(GaitReference, topics.GAIT_REFERENCE, got.append, listener_qos)
    proc = subprocess.Popen(
        [executable_path('fes_model', 'gait_player'), '--ros-args', '-p', 'rate:=2.0',
         '-p', 'wait_for_subscribers_s:=15.0', '-p', 'preview_horizon_s:=0.3'],
        env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        output = play_to_end(proc, node, 40.0, lambda: len(got) >= len(traj.time_s))
    finally:
        node.destroy_node()
    assert proc.returncode == 0, output
    # keep-last-1 QoS may drop a message under load; nearly all arrive, in order
    assert len(got) >= 0.9 * len(traj.time_s)
    first = got[0]
    assert len(first.sample) == 16 and first.preview_step_s == pytest.approx(0.02)
    assert first.hip_angle_max_rad == pytest.approx(traj.hip_angle_max_rad)
    assert first.knee_angle_max_rad == pytest.approx(traj.knee_angle_max_rad)
    knees = [m.sample[0].knee_angle_rad for m in got]
    assert knees[0] == pytest.approx(traj.knee_angle_rad[0])
    assert knees[-1] == pytest.approx(traj.knee_angle_rad[-1])
    assert first.sample[15].knee_angle_rad == pytest.approx(
        np.interp(0.3, traj.time_s, traj.knee_angle_rad))
