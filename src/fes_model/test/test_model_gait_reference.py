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

from fes_model.gait_reference import load_reference_gait, preview_window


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
