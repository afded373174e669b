"""The ros2 launch files and the description they start, checked without ``launch``.

``launch`` and ``launch_ros`` are not installable from PyPI, so the launch files
(``src/fes_bringup/launch/*.launch.py``) and the module that turns the system description into
launch actions (``fes_bringup/ros_launch.py``) are checked statically here: they parse, import
only names of the documented ROS 2 Jazzy ``launch`` (3.4) / ``launch_ros`` (0.26) API and call
them with keywords those take; the launch files are installed where ``ros2 launch fes_bringup
<file>`` looks; and every argument combination they accept describes executables and parameter
files that exist. Running them with the real ``launch`` (LaunchService) was done by hand in a
scratch environment (docs/lab_setup.md, "Checking the launch files").
"""

import ast
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from fes_bringup import system
from fes_common.testing import executable_path
import pytest

ROOT = Path(__file__).resolve().parents[1]
BRINGUP = ROOT / 'src' / 'fes_bringup'
LAUNCH_FILES = sorted((BRINGUP / 'launch').glob('*.launch.py'))
ROS_LAUNCH = BRINGUP / 'fes_bringup' / 'ros_launch.py'

# The public names of the Jazzy launch (3.4.x) and launch_ros (0.26.x) modules used here, as
# their __init__ modules export them (read from the jazzy branches of ros2/launch and
# ros2/launch_ros).
JAZZY_API = {
    'launch': {'LaunchDescription', 'LaunchService', 'LaunchContext', 'Action'},
    'launch.actions': {
        'AppendEnvironmentVariable', 'DeclareLaunchArgument', 'EmitEvent', 'ExecuteLocal',
        'ExecuteProcess', 'GroupAction', 'IncludeLaunchDescription', 'LogInfo',
        'OpaqueCoroutine', 'OpaqueFunction', 'PopEnvironment', 'PopLaunchConfigurations',
        'PushEnvironment', 'PushLaunchConfigurations', 'RegisterEventHandler',
        'ResetEnvironment', 'ResetLaunchConfigurations', 'SetEnvironmentVariable',
        'SetLaunchConfiguration', 'Shutdown', 'TimerAction', 'UnregisterEventHandler',
        'UnsetEnvironmentVariable', 'UnsetLaunchConfiguration'},
    'launch.event_handlers': {'OnExecutionComplete', 'OnIncludeLaunchDescription',
                              'OnProcessExit', 'OnProcessIO', 'OnProcessStart', 'OnShutdown'},
    'launch.substitutions': {'LaunchConfiguration', 'TextSubstitution', 'PathJoinSubstitution',
                             'EnvironmentVariable', 'PythonExpression', 'ThisLaunchFileDir'},
    'launch.launch_description_sources': {'PythonLaunchDescriptionSource',
                                          'AnyLaunchDescriptionSource'},
    'launch.conditions': {'IfCondition', 'UnlessCondition'},
    'launch_ros.actions': {'ComposableNodeContainer', 'LifecycleNode', 'LifecycleTransition',
                           'LoadComposableNodes', 'Node', 'PushROSNamespace',
                           'PushRosNamespace', 'ROSTimer', 'RosTimer', 'SetParameter',
                           'SetParametersFromFile', 'SetROSLogDir', 'SetRemap',
                           'SetUseSimTime'},
    'launch_ros.substitutions': {'ExecutableInPackage', 'FindPackage', 'FindPackagePrefix',
                                 'FindPackageShare', 'Parameter'},
    'ament_index_python.packages': {'get_package_share_directory', 'get_package_prefix'},
}
# Keywords of the constructors (Jazzy): ExecuteProcess takes those of ExecuteLocal, Node those
# of ExecuteProcess, LifecycleNode those of Node (and requires name and namespace).
_EXECUTE_LOCAL = {'shell', 'sigterm_timeout', 'sigkill_timeout', 'emulate_tty', 'output',
                  'output_format', 'cached_output', 'log_cmd', 'on_exit', 'respawn',
                  'respawn_delay', 'respawn_max_retries', 'condition'}
_EXECUTE_PROCESS = {'cmd', 'prefix', 'name', 'cwd', 'env', 'additional_env'} | _EXECUTE_LOCAL
_NODE = {'executable', 'package', 'name', 'namespace', 'exec_name', 'parameters', 'remappings',
         'ros_arguments', 'arguments'} | (_EXECUTE_PROCESS - {'cmd'})
KEYWORDS = {
    'ExecuteProcess': _EXECUTE_PROCESS,
    'Node': _NODE,
    'LifecycleNode': _NODE,
    'DeclareLaunchArgument': {'name', 'default_value', 'description', 'choices', 'condition'},
    'OpaqueFunction': {'function', 'args', 'kwargs', 'condition'},
    'RegisterEventHandler': {'event_handler', 'condition'},
    'OnProcessIO': {'target_action', 'on_stdin', 'on_stdout', 'on_stderr'},
    'Shutdown': {'reason', 'condition'},
    'LogInfo': {'msg', 'condition'},
    'ExecutableInPackage': {'executable', 'package'},
    'IncludeLaunchDescription': {'launch_description_source', 'launch_arguments', 'condition'},
    'PythonLaunchDescriptionSource': {'launch_file_path'},
    'LaunchConfiguration': {'variable_name', 'default'},
    'LaunchDescription': {'initial_entities', 'deprecated_reason'},
}
REQUIRED = {'LifecycleNode': {'name', 'namespace'}, 'Node': {'executable'},
            'ExecuteProcess': {'cmd'}}


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno


def _calls(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            yield node.func.id, node


def launch_api_problems(path):
    """Return what a launch-side file uses beyond the documented Jazzy API (empty: nothing)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    problems = []
    for module, names, line in _imports(tree):
        top = module.split('.')[0]
        if top not in ('launch', 'launch_ros') and module != 'ament_index_python.packages':
            continue
        if module not in JAZZY_API:
            problems.append(f'{path.name}:{line}: module {module} is not in the checked API')
            continue
        problems += [f'{path.name}:{line}: {module}.{n} is not a Jazzy name'
                     for n in names if n not in JAZZY_API[module]]
    for name, call in _calls(tree):
        if name not in KEYWORDS:
            continue
        given = {k.arg for k in call.keywords if k.arg is not None}
        problems += [f'{path.name}:{call.lineno}: {name}({k}=...) is not a Jazzy keyword'
                     for k in sorted(given - KEYWORDS[name])]
        has_splat = any(k.arg is None for k in call.keywords)
        missing = REQUIRED.get(name, set()) - given
        if missing and not has_splat:
            problems.append(f'{path.name}:{call.lineno}: {name} needs {sorted(missing)}')
    return problems


def test_the_checker_finds_a_name_and_a_keyword_that_jazzy_does_not_have(tmp_path):
    bad = tmp_path / 'bad.launch.py'
    bad.write_text('from launch_ros.actions import Node, ComposableNodeRunner\n'
                   'from launch_ros.actions import LifecycleNode\n'
                   'Node(executable="x", node_executable="x")\n'
                   'LifecycleNode(name="b", executable="x", autostart=True)\n')
    problems = launch_api_problems(bad)
    assert any('ComposableNodeRunner' in p for p in problems)
    assert any('node_executable' in p for p in problems)
    assert any('autostart' in p for p in problems)
    assert any("needs ['namespace']" in p for p in problems)


@pytest.mark.parametrize('path', [*LAUNCH_FILES, ROS_LAUNCH], ids=lambda p: p.name)
def test_launch_side_uses_only_the_documented_jazzy_api(path):
    assert launch_api_problems(path) == []


def test_three_launch_files_each_with_generate_launch_description():
    assert {p.name for p in LAUNCH_FILES} == {
        'closed_loop.launch.py', 'stimulator_bridge.launch.py', 'hil.launch.py'}
    for path in LAUNCH_FILES:
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
                   for n in tree.body), path.name


def test_launch_files_are_installed_where_ros2_launch_looks():
    share = Path(get_package_share_directory('fes_bringup'))
    for path in LAUNCH_FILES:
        assert (share / 'launch' / path.name).is_file(), path.name
    assert (share / 'config' / 'foxglove' / 'fes_clinician_layout.json').is_file()


def _check_description(nodes):
    for spec in nodes:
        executable_path(spec.package, spec.executable)
        for path in spec.params_files:
            assert Path(path).is_file(), path
        if spec.after:
            before = [n.name for n in nodes[:nodes.index(spec)]]
            assert spec.after in before, (spec.name, spec.after)


@pytest.mark.parametrize('subject', system.SUBJECTS)
@pytest.mark.parametrize('transport', system.LOOP_TRANSPORTS)
def test_every_closed_loop_argument_set_describes_existing_executables(
        subject, transport, tmp_path):
    values = {'subject': subject, 'transport': transport, 'output_dir': str(tmp_path)}
    if transport == 'serial':
        values['serial_port'] = '/dev/ttyUSB0'
    nodes = system.closed_loop_from_launch_args(values)
    _check_description(nodes)
    names = [n.name for n in nodes]
    assert names[-1] == 'gait_player' and nodes[-1].ends_system
    assert names[:1] == ['recorder'] and 'live_view' in names
    bridge = next(n for n in nodes if n.name == 'stimulator_bridge')
    assert bridge.lifecycle and bridge.params_files == (str(system.params_file(subject)),)
    params = bridge.parameter_dict()
    assert params['transport'] == ('mock' if transport == 'mock' else 'serial')
    if transport == 'serial_emulator':
        assert bridge.after == 'emulator'
        emulator = nodes[names.index('emulator')]
        assert params['serial_port'] == emulator.ready_path and not emulator.ros
    plant = next(n for n in nodes if n.name == 'plant').parameter_dict()
    assert plant['input_mode'] == 'stimulation'
    # The plant starts at the gait's first sample (shipped gait: knee flexed 7-65 deg).
    assert 0.05 < plant['initial_knee_angle_rad'] < 1.2


def test_launch_arguments_are_checked_and_named():
    with pytest.raises(ValueError, match='transport.*mock, serial_emulator, serial'):
        system.closed_loop_from_launch_args({'transport': 'usb'})
    with pytest.raises(ValueError, match='serial_port'):
        system.closed_loop_from_launch_args({'transport': 'serial'})
    with pytest.raises(ValueError, match='unknown launch argument.*subjct'):
        system.closed_loop_from_launch_args({'subjct': 'able_bodied'})
    with pytest.raises(FileNotFoundError, match='subjects available'):
        system.closed_loop_from_launch_args({'subject': 'nobody'})
    with pytest.raises(ValueError, match='live_view_port'):
        system.closed_loop_from_launch_args({'live_view_port': 'eighty'})
    nodes = system.closed_loop_from_launch_args({'record': 'false', 'live_view': 'false'})
    assert [n.name for n in nodes] == ['plant', 'stimulator_bridge', 'controller',
                                       'gait_player']


def test_bridge_alone_autostart_reaches_the_node_parameter():
    (on,) = system.bridge_alone_from_launch_args({})
    (off,) = system.bridge_alone_from_launch_args({'autostart': 'false',
                                                   'subject': 'paraplegic_t10'})
    assert 'autostart' not in on.parameter_dict()
    assert off.parameter_dict()['autostart'] is False
    assert '-p' in off.args and 'autostart:=false' in off.args
    assert off.lifecycle and off.params_files == (str(system.params_file('paraplegic_t10')),)
    _check_description((on, off))


def test_node_spec_command_line_is_the_ros2_run_form():
    spec = system.NodeSpec('plant', 'fes_model', 'plant', arguments=('--x', 1),
                           params_files=('/p.yaml',),
                           parameters=(('a', True), ('b', 0.5), ('c', ('u', 'v:/w'))),
                           remappings=(('/in', '/out'),))
    assert spec.args == ('--x', '1', '--ros-args', '-r', '__node:=plant', '--params-file',
                         '/p.yaml', '-p', 'a:=true', '-p', 'b:=0.5', '-p', "c:=[u, 'v:/w']",
                         '-r', '/in:=/out')
    assert spec.parameter_dict() == {'a': True, 'b': 0.5, 'c': ['u', 'v:/w']}


def test_the_gait_player_waits_for_the_loop_and_the_nodes_asked_for(tmp_path):
    """A stall test's probe is awaited too: it times the stall from the first window's stamp."""
    loop = ['plant', 'controller', 'stimulator_bridge:/fes/excitation']
    nodes = system.closed_loop(run_dir=tmp_path / 'a', player_waits_for=('stall_probe',))
    assert list(nodes[-1].parameter_dict()['wait_for_nodes']) == [*loop, 'stall_probe']
    nodes = system.closed_loop(run_dir=tmp_path / 'b')
    assert list(nodes[-1].parameter_dict()['wait_for_nodes']) == loop
