"""The system in one place: the nodes of the closed loop, their packages, parameters and order.

Every node of the loop is its own process, started as ``ros2 run`` starts it
(``<package> <executable> <arguments> --ros-args -r __node:=<name> --params-file <file> -p
<name>:=<value> -r <from>:=<to>``). Two launchers start the system from these descriptions, so
they run the same system:

- the suite's own launcher (:mod:`fes_bringup.launch`, used by the main job
  :mod:`fes_bringup.demo`, the loop benchmark and the system tests), which needs nothing but
  the workspace;
- the ``ros2 launch`` files of a real ROS 2 Jazzy install (``launch/*.launch.py`` of this
  package), which turn each :class:`NodeSpec` into a ``launch_ros.actions.Node`` (or
  ``LifecycleNode``, or a plain ``ExecuteProcess`` for a process that is not a ROS node) with
  the same executable, name, parameter files, parameters, arguments and remappings
  (:func:`closed_loop`, :func:`bridge_alone`; the launch arguments are :data:`CLOSED_LOOP_ARGS`
  and :data:`BRIDGE_ARGS`).

========================  ======================  =========================================
node                      package / executable    parameters
========================  ======================  =========================================
``recorder``              fes_bags recorder       ``--output <bag>`` (every topic)
``emulator``              fes_stimulator_bridge   ``--link <pty>`` (``serial_emulator`` only;
                          sciencemode2_emulator   not a ROS node)
``plant``                 fes_model plant         subject file, ``input_mode:=stimulation``,
                                                  initial state = the gait's first sample
``stimulator_bridge``     fes_stimulator_bridge   subject file, ``transport:=mock|serial``,
                                                  ``serial_port``, ``autostart`` (lifecycle)
``controller``            fes_controller          subject file
``gait_player``           fes_model gait_player   ``bag:=<gait bag>``, preview, lead-in; waits
                                                  for the plant and the controller
``live_view``             fes_bringup live_view   ``port`` (optional: the Foxglove live view)
========================  ======================  =========================================

The parameter files are ``config/params/<subject>.yaml`` of the repository (installed to
``share/fes_bringup/config/params``), one section per node.
"""

from dataclasses import dataclass, replace
import datetime
import os
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from fes_bags.reference_gait import default_gait_bag
from fes_common import topics
from fes_model.gait_reference import load_reference_gait
import yaml

SUBJECTS = ('able_bodied', 'paraplegic_t10')
# The nodes of the loop proper (the recorder, the emulator and the gait player come and go).
LOOP_NODE_NAMES = ('plant', 'stimulator_bridge', 'controller')
BRIDGE_TRANSPORTS = ('mock', 'serial')
#: How the closed loop reaches its stimulator: the bridge's mock device, the RehaStim2 emulator
#: on a pseudo-terminal (hardware in the loop without hardware), a real RehaStim2 on a port.
LOOP_TRANSPORTS = ('mock', 'serial_emulator', 'serial')
#: The live view's default WebSocket port (the Foxglove app's default for a Foxglove WebSocket).
LIVE_VIEW_PORT = 8765
#: How long the gait player waits for the plant and the controller (the controller's first
#: start compiles its solver, about a minute on a loaded 2-core PC), s.
GAIT_WAIT_S = 300.0
#: The first gait window goes out this long before the trial starts at its stamp, s.
LEAD_IN_S = 0.5


@dataclass(frozen=True)
class LaunchArg:
    """A launch argument: name, default (text, as on a command line), description, choices."""

    name: str
    default: str
    description: str
    choices: tuple = ()


#: The arguments of ``closed_loop.launch.py``, the parameters of :func:`closed_loop`.
CLOSED_LOOP_ARGS = (
    LaunchArg('subject', 'able_bodied', 'subject profile: config/params/<subject>.yaml'),
    LaunchArg('transport', 'mock', 'stimulator: the mock device of the bridge, the RehaStim2 '
              'emulator on a pty, or a real RehaStim2 on serial_port', LOOP_TRANSPORTS),
    LaunchArg('serial_port', '', 'serial device of the RehaStim2 (transport:=serial), e.g. '
              '/dev/serial/by-id/usb-...'),
    LaunchArg('gait_bag', '', 'gait bag to play (empty: the shipped bags/reference_gait)'),
    LaunchArg('record', 'true', 'record every topic into <output_dir>/<run>/<subject>/bag',
              ('true', 'false')),
    LaunchArg('output_dir', '~/fes_runs', 'where the run directory goes'),
    LaunchArg('live_view', 'true', 'serve the topics to the Foxglove app (Foxglove WebSocket)',
              ('true', 'false')),
    LaunchArg('live_view_port', str(LIVE_VIEW_PORT), 'port of the live view (ws://<host>:port)'),
)

#: The arguments of ``stimulator_bridge.launch.py``, the parameters of :func:`bridge_alone`.
BRIDGE_ARGS = (
    LaunchArg('subject', 'able_bodied', 'subject profile: config/params/<subject>.yaml'),
    LaunchArg('transport', 'mock', 'bridge transport', ('mock', 'serial')),
    LaunchArg('serial_port', '', 'serial device of the RehaStim2 (transport:=serial)'),
    LaunchArg('autostart', 'true', 'configure and activate at start; false: the bridge waits '
              'unconfigured for `ros2 lifecycle set /stimulator_bridge configure`',
              ('true', 'false')),
)


@dataclass(frozen=True)
class NodeSpec:
    """One process of the system: ``ros2 run <package> <executable>`` with its configuration.

    Attributes
    ----------
    name : str
        Node name (``-r __node:=<name>``) and process label.
    package, executable : str
        Where ``ros2 run`` finds it.
    arguments : tuple of str
        The program's own arguments (before ``--ros-args``).
    params_files : tuple of str
        ``--params-file`` paths, in order.
    parameters : tuple of (str, value)
        ``-p name:=value`` after the files (bool, int, float or str values).
    remappings : tuple of (str, str)
        ``-r from:=to`` topic remappings.
    ros : bool
        False for a process that is not a ROS node (no ``--ros-args``).
    lifecycle : bool
        A lifecycle node (``launch_ros.actions.LifecycleNode`` in a launch file).
    after : str
        Start only once the process of this name is ready (its ``ready_path`` exists; it
        prints a line on stdout when it does).
    ready_path : str
        A path this process creates when it is ready (the emulator's pty link).
    ends_system : bool
        When this process ends, the whole system is stopped (the gait player: the trial is
        over; a launch file shuts down, the main job stops every node).
    """

    name: str
    package: str
    executable: str
    arguments: tuple = ()
    params_files: tuple = ()
    parameters: tuple = ()
    remappings: tuple = ()
    ros: bool = True
    lifecycle: bool = False
    after: str = ''
    ready_path: str = ''
    ends_system: bool = False

    def ros_arguments(self) -> tuple:
        """Return the ``--ros-args`` part of the command line (empty: the process is no node)."""
        if not self.ros:
            return ()
        args = ['--ros-args', '-r', f'__node:={self.name}']
        for path in self.params_files:
            args += ['--params-file', str(path)]
        for name, value in self.parameters:
            args += ['-p', f'{name}:={parameter_text(value)}']
        for src, dst in self.remappings:
            args += ['-r', f'{src}:={dst}']
        return tuple(args)

    @property
    def args(self) -> tuple:
        """Everything after the executable on its command line."""
        return tuple(str(a) for a in self.arguments) + self.ros_arguments()

    def parameter_dict(self) -> dict:
        """Return the ``-p`` parameters as a dict (a launch file's ``parameters=[..., dict]``)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.parameters}


def parameter_text(value) -> str:
    """Write a parameter value as ``-p name:=<text>`` takes it (YAML: true, 0.5, text)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        # YAML flow form, strings quoted where YAML needs it (a ':' in 'node:/topic').
        return yaml.safe_dump(list(value), default_flow_style=True, width=1 << 16).strip()
    return str(value)


def repo_root() -> Path:
    """Return the repository root (where ``config/`` lives), walking up from here."""
    for parent in Path(__file__).resolve().parents:
        if (parent / 'config' / 'params').is_dir():
            return parent
    return Path.cwd()


def params_dirs():
    """Directories searched for ``<subject>.yaml``: the repository's, then the installed one."""
    dirs = [repo_root() / 'config' / 'params']
    try:
        dirs.append(Path(get_package_share_directory('fes_bringup')) / 'config' / 'params')
    except PackageNotFoundError:
        pass
    return dirs


def params_file(subject) -> Path:
    """Return the per-subject ROS parameter file, ``config/params/<subject>.yaml``.

    Raises
    ------
    FileNotFoundError
        If no such file exists; the message lists the subjects that have one.
    """
    dirs = params_dirs()
    for directory in dirs:
        path = directory / f'{subject}.yaml'
        if path.is_file():
            return path
    available = sorted({p.stem for d in dirs if d.is_dir() for p in d.glob('*.yaml')})
    raise FileNotFoundError(f'parameter file {dirs[0] / f"{subject}.yaml"} not found; '
                            f'subjects available: {", ".join(available)}')


def recorder(bag_dir) -> NodeSpec:
    """Describe the recorder, writing every topic to the bag directory ``bag_dir``."""
    return NodeSpec('recorder', 'fes_bags', 'recorder', ('--output', str(bag_dir)))


def emulator(link) -> NodeSpec:
    """Describe the RehaStim2 emulator on a pseudo-terminal whose path is linked at ``link``."""
    return NodeSpec('emulator', 'fes_stimulator_bridge', 'sciencemode2_emulator',
                    ('--link', str(link)), ros=False, ready_path=str(link))


def stimulator_bridge(params, transport='mock', serial_port='', autostart=True,
                      after='') -> NodeSpec:
    """Describe the stimulator bridge (a lifecycle node) for the parameter file ``params``.

    Raises
    ------
    ValueError
        On another transport, or a serial transport without a port.
    """
    if transport not in BRIDGE_TRANSPORTS:
        raise ValueError(f'bridge transport {transport!r}: one of '
                         f'{", ".join(BRIDGE_TRANSPORTS)}')
    if transport == 'serial' and not serial_port:
        raise ValueError('the serial transport needs a serial port (e.g. /dev/ttyUSB0)')
    parameters = (('transport', transport),)
    if serial_port:
        parameters += (('serial_port', str(serial_port)),)
    if not autostart:
        parameters += (('autostart', False),)
    return NodeSpec('stimulator_bridge', 'fes_stimulator_bridge', 'stimulator_bridge',
                    params_files=(str(params),), parameters=parameters, lifecycle=True,
                    after=after)


def loop_nodes(params, bridge_transport='mock', serial_port='', initial_state=None,
               bridge_after='') -> tuple:
    """Describe the plant, the stimulator bridge and the controller for the file ``params``.

    The plant takes the stimulation the bridge delivered (``input_mode:=stimulation``),
    starting from ``initial_state`` (``{'hip_angle_rad': ..., ...}``: its ``initial_*``
    parameters) when given; the bridge drives its mock device or, with
    ``bridge_transport='serial'``, the device (or the emulator) on ``serial_port``.

    Raises
    ------
    ValueError
        On another transport, or a serial transport without a port.
    """
    bridge = stimulator_bridge(params, bridge_transport, serial_port, after=bridge_after)
    plant_params = (('input_mode', 'stimulation'),) + plant_initial_parameters(initial_state)
    files = (str(params),)
    return (NodeSpec('plant', 'fes_model', 'plant', params_files=files,
                     parameters=plant_params),
            bridge,
            NodeSpec('controller', 'fes_controller', 'controller', params_files=files))


def gait_player(**params) -> NodeSpec:
    """Describe the gait player with ROS parameters ``params`` (``bag``, ``loop``, ...)."""
    return NodeSpec('gait_player', 'fes_model', 'gait_player',
                    parameters=tuple((k, str(v) if isinstance(v, Path) else v)
                                     for k, v in params.items()))


def live_view(port=LIVE_VIEW_PORT, host='127.0.0.1') -> NodeSpec:
    """Describe the live view: the suite's topics to the Foxglove app on ``ws://host:port``."""
    return NodeSpec('live_view', 'fes_bringup', 'live_view',
                    parameters=(('port', int(port)), ('host', str(host))))


def plant_initial_parameters(initial_state) -> tuple:
    """Return the plant's ``initial_*`` parameters, ``(name, value)``, of a leg state.

    ``initial_state``: ``{'hip_angle_rad': ..., ...}`` as :func:`gait_start_state` gives it, or
    None (none).
    """
    return tuple((f'initial_{key}', float(value)) for key, value in (initial_state or {}).items())


def gait_start_state(trajectory) -> dict:
    """Return the leg state at the gait's first sample (the plant's ``initial_*`` parameters)."""
    return {'hip_angle_rad': float(trajectory.hip_angle_rad[0]),
            'hip_velocity_rad_s': float(trajectory.hip_velocity_rad_s[0]),
            'knee_angle_rad': float(trajectory.knee_angle_rad[0]),
            'knee_velocity_rad_s': float(trajectory.knee_velocity_rad_s[0])}


def truthy(text) -> bool:
    """Read a launch argument's true/false (also a bool), naming the value when it is neither."""
    if isinstance(text, bool):
        return text
    low = str(text).strip().lower()
    if low in ('true', '1', 'yes', 'on'):
        return True
    if low in ('false', '0', 'no', 'off'):
        return False
    raise ValueError(f'{text!r} is not true or false')


def run_directory(output_dir, name=None) -> Path:
    """Return the directory of one run: ``<output_dir>/<name>`` (default name: date and time)."""
    name = name or datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
    return Path(os.path.expanduser(str(output_dir))) / name


def closed_loop(subject='able_bodied', transport='mock', serial_port='', gait_bag='',
                record=True, output_dir='~/fes_runs', live_view_on=False,
                live_view_port=LIVE_VIEW_PORT, run_dir=None, preview_horizon_s=0.6,
                preview_step_s=None, lead_in_s=LEAD_IN_S, trajectory=None,
                player_waits_for=()) -> tuple:
    """Describe the whole closed loop of one subject, in start order (the gait player last).

    Recorder (``record``), emulator (``transport='serial_emulator'``), plant, stimulator bridge,
    controller, live view (``live_view_on``), then the gait player, which plays the gait once
    as soon as the plant and the controller subscribe to it (the controller subscribes once its
    solver is built) and the bridge to the excitations. The plant starts at the gait's first
    sample. The run's files go to ``run_dir`` (default: a new
    ``<output_dir>/<date-time>/<subject>``, created here): the bag in ``bag/``, the emulator's
    pty link. ``player_waits_for``: further nodes whose subscription to the gait the player
    awaits (a test's probe that must see the first window, whose stamp is the trial start).

    Raises
    ------
    ValueError
        On an unknown transport, or ``serial`` without a port.
    FileNotFoundError
        If the subject has no parameter file or the gait bag does not exist.
    """
    if transport not in LOOP_TRANSPORTS:
        raise ValueError(f'transport {transport!r}: one of {", ".join(LOOP_TRANSPORTS)}')
    if transport == 'serial' and not serial_port:
        raise ValueError('transport serial needs serial_port (e.g. /dev/ttyUSB0)')
    params = params_file(subject)
    bag = Path(os.path.expanduser(str(gait_bag))) if gait_bag else default_gait_bag()
    if trajectory is None:
        if not bag.exists():
            raise FileNotFoundError(f'gait bag {bag} not found')
        trajectory = load_reference_gait(bag)
    run_dir = Path(run_dir) if run_dir is not None else run_directory(output_dir) / subject
    # The run's files (the bag, the emulator's pty link) go here: made now, for either launcher.
    run_dir.mkdir(parents=True, exist_ok=True)
    nodes = []
    if record:
        nodes.append(recorder(run_dir / 'bag'))
    bridge_after = ''
    if transport == 'serial_emulator':
        serial_port = str(run_dir / 'sciencemode2_pty')
        nodes.append(emulator(serial_port))
        bridge_after = 'emulator'
    bridge_transport = 'mock' if transport == 'mock' else 'serial'
    nodes += loop_nodes(params, bridge_transport, serial_port, gait_start_state(trajectory),
                        bridge_after=bridge_after)
    if live_view_on:
        nodes.append(live_view(live_view_port))
    player = {'bag': str(bag), 'exit_at_end': True, 'preview_horizon_s': float(preview_horizon_s),
              'lead_in_s': float(lead_in_s), 'wait_for_subscribers_s': GAIT_WAIT_S,
              'wait_for_nodes': ('plant', 'controller',
                                 f'stimulator_bridge:{topics.EXCITATION}',
                                 *player_waits_for)}
    if preview_step_s is not None:
        player['preview_step_s'] = float(preview_step_s)
    nodes.append(replace(gait_player(**player), ends_system=True))
    return tuple(nodes)


def closed_loop_from_launch_args(values) -> tuple:
    """:func:`closed_loop` for the text values of :data:`CLOSED_LOOP_ARGS` (a launch file's).

    Raises
    ------
    ValueError
        On a value that is not what its argument takes, naming the argument.
    """
    args = _launch_values(CLOSED_LOOP_ARGS, values)
    try:
        port = int(args['live_view_port'])
    except ValueError:
        raise ValueError(f'live_view_port:={args["live_view_port"]!r} is not a port number')
    return closed_loop(args['subject'], args['transport'], args['serial_port'],
                       args['gait_bag'], record=truthy(args['record']),
                       output_dir=args['output_dir'], live_view_on=truthy(args['live_view']),
                       live_view_port=port)


def bridge_alone_from_launch_args(values) -> tuple:
    """:func:`bridge_alone` for the text values of :data:`BRIDGE_ARGS`."""
    args = _launch_values(BRIDGE_ARGS, values)
    return bridge_alone(args['subject'], args['transport'], args['serial_port'],
                        truthy(args['autostart']))


def _launch_values(declared, values) -> dict:
    """Return every declared argument's value (its default when not given), choices checked."""
    out = {}
    for arg in declared:
        value = str(values.get(arg.name, arg.default))
        if arg.choices and value.lower() not in arg.choices:
            raise ValueError(f'{arg.name}:={value!r}: one of {", ".join(arg.choices)}')
        out[arg.name] = value.lower() if arg.choices else value
    unknown = sorted(set(values) - {a.name for a in declared})
    if unknown:
        raise ValueError(f'unknown launch argument(s) {", ".join(unknown)}; known: '
                         f'{", ".join(a.name for a in declared)}')
    return out


def bridge_alone(subject='able_bodied', transport='mock', serial_port='', autostart=True):
    """Describe the stimulator bridge alone (its lifecycle driven by hand when not autostart)."""
    return (stimulator_bridge(params_file(subject), transport, serial_port, autostart),)
