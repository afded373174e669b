"""Start the suite's nodes as separate processes and stop them in a safe order.

``ros2 launch`` is not installable from PyPI, so this is the suite's small launcher: every node is
its own process, resolved as ``ros2 run`` resolves it (``<prefix>/lib/<pkg>/<exe>``), its output
goes to a log file, and :meth:`ProcessGroup.stop_all` ends them in reverse start order with
SIGINT (escalating to SIGTERM, then SIGKILL), so the controller stops first and the stimulator
bridge gets to send its stop before the plant and the recorder go.
"""

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from fes_common.testing import child_env, executable_path
import rclpy


class LaunchError(RuntimeError):
    """A process of the group failed to start or died early; the message names it and its log."""


@dataclass
class ManagedProcess:
    """One child process of a :class:`ProcessGroup`."""

    name: str
    cmd: list
    log_path: Path
    popen: subprocess.Popen = None
    log_file: object = None
    returncode: int = None
    stop_signal: str = ''
    extra: dict = field(default_factory=dict)

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.popen is not None and self.popen.poll() is None

    def log_tail(self, lines=20) -> str:
        """Return the last ``lines`` lines of the process log."""
        try:
            text = Path(self.log_path).read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


class ProcessGroup:
    """Processes started together and stopped together, in reverse order."""

    def __init__(self, log_dir, env=None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        # Each child's environment is built when it starts (start), from the environment of
        # that moment: the loop's real-time request is the one of the block the child starts
        # in (fes_common.realtime.loop_children_priority), not of the group's creation.
        self.extra_env = dict(env or {})
        self.processes = []

    def start(self, name, cmd, env=None) -> ManagedProcess:
        """Start ``cmd`` (a list) with its output in ``<log_dir>/<name>.log``."""
        log_path = self.log_dir / f'{name}.log'
        log_file = open(log_path, 'w', buffering=1)
        proc_env = child_env({**self.extra_env, **(env or {})})
        popen = subprocess.Popen([str(c) for c in cmd], stdout=log_file,
                                 stderr=subprocess.STDOUT, env=proc_env,
                                 start_new_session=True)
        managed = ManagedProcess(name=name, cmd=list(cmd), log_path=log_path, popen=popen,
                                 log_file=log_file)
        self.processes.append(managed)
        return managed

    def start_node(self, name, package, executable, args=(), env=None) -> ManagedProcess:
        """Start ``ros2 run package executable args...`` as process ``name``."""
        return self.start(name, [executable_path(package, executable), *args], env=env)

    def start_spec(self, spec, env=None) -> ManagedProcess:
        """Start the node described by ``spec`` (a :class:`fes_bringup.system.NodeSpec`)."""
        return self.start_node(spec.name, spec.package, spec.executable, spec.args, env=env)

    def start_specs(self, specs, env=None, ready_timeout_s=10.0) -> list:
        """Start the nodes described by ``specs`` in order; return their processes.

        A spec whose ``after`` names an earlier one starts once that one is ready (its
        ``ready_path`` exists), as the launch files start it on that process's first output.
        """
        started = {}
        for spec in specs:
            if spec.after:
                before = next((s for s in specs if s.name == spec.after), None)
                if before is None or before.name not in started:
                    raise LaunchError(f'{spec.name} is to start after {spec.after!r}, which is '
                                      'not started before it')
                if before.ready_path:
                    self.wait_for_path(before.ready_path, ready_timeout_s,
                                       f'{before.name} did not become ready')
            started[spec.name] = self.start_spec(spec, env=env)
        return list(started.values())

    def wait_for_path(self, path, timeout_s=10.0, what='') -> None:
        """Wait until ``path`` exists, checking the processes meanwhile.

        Raises
        ------
        LaunchError
            On time-out (naming ``what``) or when a process died.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.check_alive()
            if os.path.exists(path):
                return
            time.sleep(0.05)
        raise LaunchError(f'{path} did not appear within {timeout_s:.0f} s'
                          + (f' ({what})' if what else ''))

    def check_alive(self):
        """Raise :class:`LaunchError` if a process that should run has exited."""
        for proc in self.processes:
            if proc.popen.poll() is not None and not proc.stop_signal:
                raise LaunchError(
                    f'process {proc.name!r} exited with code {proc.popen.returncode}; '
                    f'see {proc.log_path}:\n{proc.log_tail()}')

    def stop(self, proc: ManagedProcess, timeout_s=8.0) -> int:
        """Stop one process: SIGINT, then SIGTERM, then SIGKILL; return its exit code."""
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 3.0)):
            if proc.popen.poll() is not None:
                break
            proc.stop_signal = proc.stop_signal or sig.name
            try:
                proc.popen.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                proc.popen.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        proc.returncode = proc.popen.wait()
        if proc.log_file:
            proc.log_file.close()
        return proc.returncode

    def stop_all(self, timeout_s=8.0) -> dict:
        """Stop every process in reverse start order; return ``{name: returncode}``."""
        codes = {}
        for proc in reversed(self.processes):
            codes[proc.name] = self.stop(proc, timeout_s)
        return codes

    def __enter__(self):
        """Enter: nothing to do, processes start on :meth:`start`."""
        return self

    def __exit__(self, *exc):
        """Leave: stop whatever still runs."""
        self.stop_all()
        return False


def wait_for_nodes(probe_node, names, timeout_s=20.0, group=None) -> None:
    """Wait until every node in ``names`` is visible in the ROS graph.

    Raises
    ------
    LaunchError
        On time-out, naming the nodes that never appeared, or when a process of ``group`` died.
    """
    deadline = time.monotonic() + timeout_s
    wanted = {n.lstrip('/') for n in names}
    while time.monotonic() < deadline:
        if group is not None:
            group.check_alive()
        present = set(probe_node.get_node_names())
        if wanted <= present:
            return
        rclpy.spin_once(probe_node, timeout_sec=0.1)
    missing = sorted(wanted - set(probe_node.get_node_names()))
    raise LaunchError(f'nodes never appeared in the ROS graph: {missing} '
                      f'(ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")})')


def wait_for_names_free(probe_node, names, timeout_s=25.0, settle_s=0.5) -> None:
    """Wait until no node in ``names`` is in the ROS graph (before starting them again).

    A process killed with SIGKILL stays in the graph until its DDS lease runs out (20 s by
    default): a wait for its name would find the ghost, not the new process.

    Raises
    ------
    LaunchError
        On time-out, naming the nodes still there.
    """
    wanted = {n.lstrip('/') for n in names}
    # A probe node made a moment ago has not discovered the graph yet: let it settle first.
    settle = time.monotonic() + settle_s
    while time.monotonic() < settle:
        rclpy.spin_once(probe_node, timeout_sec=0.05)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not wanted & set(probe_node.get_node_names()):
            return
        rclpy.spin_once(probe_node, timeout_sec=0.1)
    taken = sorted(wanted & set(probe_node.get_node_names()))
    raise LaunchError(f'nodes still in the ROS graph after {timeout_s:.0f} s: {taken}: another '
                      'system runs on ROS_DOMAIN_ID='
                      f'{os.environ.get("ROS_DOMAIN_ID", "0")} (choose a domain of your own)')


def wait_for_message(probe_node, msg_type, topic, qos_profile, timeout_s, group=None,
                     what=None):
    """Wait for the first message on ``topic`` (a node's sign that it is ready).

    Parameters
    ----------
    probe_node : rclpy.node.Node
        Node to subscribe and spin with.
    msg_type, topic, qos_profile
        The subscription.
    timeout_s : float
        Time-out, s.
    group : ProcessGroup, optional
        Its processes are checked while waiting (a crash ends the wait with its log).
    what : str, optional
        What is awaited, for the error message.

    Returns
    -------
    object
        The first message.

    Raises
    ------
    LaunchError
        On time-out or when a process of ``group`` died.
    """
    received = []
    sub = probe_node.create_subscription(msg_type, topic, received.append, qos_profile)
    try:
        deadline = time.monotonic() + timeout_s
        while not received and time.monotonic() < deadline:
            if group is not None:
                group.check_alive()
            rclpy.spin_once(probe_node, timeout_sec=0.1)
        if not received:
            raise LaunchError(f'no message on {topic} within {timeout_s:.0f} s'
                              + (f' ({what})' if what else '')
                              + f' (ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")})')
        return received[0]
    finally:
        probe_node.destroy_subscription(sub)
