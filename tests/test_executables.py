"""Every executable resolves through the ament index (as ``ros2 run`` does) and starts."""

import os
import signal
import subprocess
import time

import pytest
from ament_index_python.packages import get_package_prefix
from fes_bringup.launch import (LaunchError, ProcessGroup, wait_for_message, wait_for_names_free,
                                wait_for_nodes)
from fes_bringup.system import params_file
from fes_common import qos
from fes_common.realtime import LOOP_RT_PRIORITY_ENV
from fes_common.testing import child_env
from fes_msgs.msg import ControllerDiagnostics

PACKAGES = ('fes_common', 'fes_bags', 'fes_model', 'fes_controller', 'fes_stimulator_bridge',
            'fes_bringup')
# Node executables: (package, executable, node name, extra ros args).
NODES = (
    ('fes_model', 'plant', 'plant'),
    ('fes_controller', 'controller', 'controller'),
    ('fes_stimulator_bridge', 'stimulator_bridge', 'stimulator_bridge'),
)


def _installed():
    found = []
    for package in PACKAGES:
        lib_dir = os.path.join(get_package_prefix(package), 'lib', package)
        if os.path.isdir(lib_dir):
            for name in sorted(os.listdir(lib_dir)):
                path = os.path.join(lib_dir, name)
                if os.path.isfile(path) and os.access(path, os.X_OK):
                    found.append((package, name))
    return found


INSTALLED = _installed()
NODE_KEYS = {(p, e) for p, e, _ in NODES}


def test_node_executables_installed():
    """The three node executables are where ``ros2 run`` looks for them."""
    assert NODE_KEYS <= set(INSTALLED), f'installed: {INSTALLED}'


@pytest.mark.parametrize('package,executable',
                         [k for k in INSTALLED if k not in NODE_KEYS])
def test_command_line_tools_answer_help(package, executable):
    """Every non-node executable answers ``--help`` with exit code 0 and a usage text."""
    path = os.path.join(get_package_prefix(package), 'lib', package, executable)
    result = subprocess.run([path, '--help'], capture_output=True, text=True, timeout=60,
                            env=child_env())
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'usage' in (result.stdout + result.stderr).lower()


@pytest.mark.parametrize('package,executable,node_name', NODES)
def test_node_starts_and_stops_cleanly(package, executable, node_name, ros_node, tmp_path):
    """The node appears in the ROS graph and exits with code 0 on SIGINT."""
    wait_for_names_free(ros_node, [node_name])  # not the ghost of a killed one
    group = ProcessGroup(tmp_path)
    proc = group.start_node(node_name, package, executable,
                            ['--ros-args', '--params-file', str(params_file('able_bodied'))])
    try:
        wait_for_nodes(ros_node, [node_name], timeout_s=30.0, group=group)
    finally:
        proc.popen.send_signal(signal.SIGINT)
        code = group.stop(proc)
    log = proc.log_path.read_text()
    assert code == 0, log
    assert 'Traceback' not in log, log


def test_wait_for_message_times_out_naming_the_topic(ros_node):
    """Nobody publishes: the wait ends after its time-out with the topic and the reason."""
    start = time.monotonic()
    with pytest.raises(LaunchError, match='/fes/test/silent.*the controller never'):
        wait_for_message(ros_node, ControllerDiagnostics, '/fes/test/silent', qos.STATE_QOS,
                         0.5, what='the controller never became ready')
    assert 0.5 <= time.monotonic() - start < 5.0


def test_wait_for_message_returns_the_first_message(ros_node):
    """A publisher in the same process: the first message is returned."""
    pub = ros_node.create_publisher(ControllerDiagnostics, '/fes/test/ready', qos.STATE_QOS)
    timer = ros_node.create_timer(0.02, lambda: pub.publish(ControllerDiagnostics(status=3)))
    try:
        msg = wait_for_message(ros_node, ControllerDiagnostics, '/fes/test/ready',
                               qos.STATE_QOS, 10.0)
    finally:
        ros_node.destroy_timer(timer)
    assert msg.status == 3


def test_group_builds_each_child_environment_when_it_starts(tmp_path, monkeypatch):
    """A child gets the environment of its start: the group's and its own extras on top.

    The loop's real-time request (``FES_LOOP_RT_PRIORITY``) is set only inside the block its
    processes start in (``loop_children_priority``), after the group was made: a child started
    inside the block gets it, one started after the block does not.
    """
    monkeypatch.delenv(LOOP_RT_PRIORITY_ENV, raising=False)
    group = ProcessGroup(tmp_path, env={'FES_TEST_GROUP': 'group', 'FES_TEST_OWN': 'group'})
    show = ['sh', '-c', f'echo "${LOOP_RT_PRIORITY_ENV}|$FES_TEST_GROUP|$FES_TEST_OWN"']
    monkeypatch.setenv(LOOP_RT_PRIORITY_ENV, '9')
    inside = group.start('inside', show, env={'FES_TEST_OWN': 'own'})
    monkeypatch.delenv(LOOP_RT_PRIORITY_ENV)
    after = group.start('after', show)
    for proc in (inside, after):
        assert proc.popen.wait(timeout=30) == 0
        group.stop(proc)
    assert inside.log_path.read_text().strip() == '9|group|own'
    assert after.log_path.read_text().strip() == '|group|group'
