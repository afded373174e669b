"""ROS 2 node ``live_view``: the suite's topics, live, in the Foxglove app.

A Foxglove WebSocket server (``foxglove-sdk``, protocol ``foxglove.websocket.v1``) on
``ws://<host>:<port>`` that serves each topic of ``topics`` as it is on the ROS graph: the
serialized message as received (message encoding ``cdr``) with the type's ``ros2msg`` schema,
the form a rosbag2 MCAP holds, so the Foxglove app decodes and plots it as it does a recorded
bag. The suite's own topics are advertised from the start (:data:`SUITE_TYPES`); any other
topic once a publisher shows its type; each is subscribed once a publisher appears (checked
every ``discovery_period_s``). Open it in the Foxglove app with "Open connection" -> "Foxglove
WebSocket" -> ``ws://localhost:8765``, and import the clinician's layout
``config/foxglove/fes_clinician_layout.json`` (installed to
``share/fes_bringup/config/foxglove``).

Parameters
----------
- ``port`` (int, default 8765; 0: any free port, the one taken is logged), ``host`` (default
  ``127.0.0.1``, this machine only; ``0.0.0.0`` serves the lab network, read
  docs/lab_setup.md first), ``topics`` (string array, default :data:`DEFAULT_TOPICS`),
  ``discovery_period_s``.

QoS: best effort and volatile, which matches any publisher; a topic whose every publisher is
transient local (the latched stimulator status) is subscribed transient local, so a viewer
sees the last status at once. The view only reads: it publishes nothing on the ROS graph.
"""

import sys

from fes_bags.bag_io import BagError, import_message_class, message_definition
from fes_common import topics
from fes_common.node_main import run_node_main, split_ros_args
import foxglove
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NODE_NAME = 'live_view'
#: What a clinician watches: desired (gait reference) and actual (leg state) hip and knee,
#: the excitations, the delivered pulse widths and currents, the stimulator's state and faults,
#: the controller's diagnostics.
DEFAULT_TOPICS = (topics.GAIT_REFERENCE, topics.LEG_STATE, topics.EXCITATION,
                  topics.STIMULATION_DELIVERED, topics.STIMULATOR_STATUS,
                  topics.CONTROLLER_DIAGNOSTICS)
SERVER_NAME = 'fes_walking live view'
#: The types of the suite's topics (their channels are advertised from the start).
SUITE_TYPES = {
    topics.GAIT_REFERENCE: 'fes_msgs/msg/GaitReference',
    topics.LEG_STATE: 'fes_msgs/msg/LegState',
    topics.JOINT_STATES: 'sensor_msgs/msg/JointState',
    topics.EXCITATION: 'fes_msgs/msg/MuscleExcitation',
    topics.CONTROLLER_DIAGNOSTICS: 'fes_msgs/msg/ControllerDiagnostics',
    topics.STIMULATION_DELIVERED: 'fes_msgs/msg/StimulationCommand',
    topics.STIMULATOR_STATUS: 'fes_msgs/msg/StimulatorStatus',
    topics.STIMULATOR_FRAMES: 'fes_msgs/msg/StimulatorFrame',
    topics.EMERGENCY_STOP: 'std_msgs/msg/Bool',
}


def subscription_qos(publisher_qos_profiles) -> QoSProfile:
    """Return the QoS that receives from every one of these publishers (pure).

    Best effort and volatile match any publisher; transient local only when every publisher
    offers it (a transient local subscription would not match a volatile publisher).
    """
    latched = bool(publisher_qos_profiles) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in publisher_qos_profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


class LiveViewNode(Node):
    """Serve ROS topics to Foxglove over its WebSocket protocol (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.declare_parameter('port', 8765, ParameterDescriptor(
            description='WebSocket port (0: any free port)', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=65535, step=1)]))
        self.declare_parameter('host', '127.0.0.1', ParameterDescriptor(
            description='Address to listen on (127.0.0.1: this machine only)', read_only=True))
        self.declare_parameter('topics', list(DEFAULT_TOPICS), ParameterDescriptor(
            description='Topics served to the Foxglove app', read_only=True,
            type=ParameterType.PARAMETER_STRING_ARRAY))
        self.declare_parameter('discovery_period_s', 0.5, ParameterDescriptor(
            description='How often topics not served yet are looked for, s', read_only=True))
        p = self.get_parameter
        self.wanted = [t for t in p('topics').value if t]
        self.channels = {}
        self.types = {}
        self.subscribed = set()
        self.counts = {}
        for topic in self.wanted:
            if topic in SUITE_TYPES:
                self.channels[topic] = self._channel(topic, SUITE_TYPES[topic])
        try:
            self.server = foxglove.start_server(name=SERVER_NAME, host=p('host').value,
                                                port=p('port').value)
        except RuntimeError as err:
            raise RuntimeError(f'{err} (port {p("port").value} on {p("host").value}: is '
                               'another live view or Foxglove bridge running? choose another '
                               'with -p port:=N, live_view_port:=N in the launch file)') from err
        self.port = self.server.port
        self.get_logger().info(
            f'Foxglove WebSocket on ws://{p("host").value}:{self.port} serving '
            f'{", ".join(self.wanted)}; in the Foxglove app: Open connection -> Foxglove '
            f'WebSocket -> ws://localhost:{self.port}')
        print(f'live_view: serving on port {self.port}', flush=True)
        self._discover()
        self.create_timer(p('discovery_period_s').value, self._discover)

    def _channel(self, topic, type_name):
        """Make the Foxglove channel of ``topic`` (type ``pkg/msg/Type``); None if unknown."""
        try:
            schema = message_definition(type_name)
            import_message_class(type_name)
        except BagError as err:
            self.get_logger().warning(f'{topic}: not served ({err})')
            return None
        self.types[topic] = type_name
        return foxglove.Channel(topic, message_encoding='cdr', schema=foxglove.Schema(
            name=type_name, encoding='ros2msg', data=schema.encode('utf-8')))

    def _discover(self):
        """Subscribe to every wanted topic that has a publisher now and is not served yet.

        The channels of the suite's own topics exist from the start (their types are known),
        so a viewer that connects early sees them at once and subscribes before data flows;
        other topics get their channel when their type shows in the graph.
        """
        missing = [t for t in self.wanted if t not in self.subscribed]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if topic not in types:
                continue
            type_name = types[topic][0]
            if topic not in self.channels:
                self.channels[topic] = self._channel(topic, type_name)
            channel = self.channels[topic]
            if channel is None or self.types.get(topic) != type_name:
                if channel is not None:
                    self.get_logger().warning(f'{topic}: published as {type_name}, served as '
                                              f'{self.types[topic]}: not served')
                self.subscribed.add(topic)
                continue
            qos = subscription_qos([i.qos_profile
                                    for i in self.get_publishers_info_by_topic(topic)])
            self.counts[topic] = 0
            self.create_subscription(import_message_class(type_name), topic,
                                     self._forward(topic, channel), qos, raw=True)
            self.subscribed.add(topic)
            self.get_logger().info(f'serving {topic} ({type_name})')

    def _forward(self, topic, channel):
        def on_message(data):
            self.counts[topic] += 1
            channel.log(bytes(data), log_time=self.get_clock().now().nanoseconds)
        return on_message

    def stop_server(self):
        """Stop the WebSocket server (clients see the connection close)."""
        self.server.stop()


LIVE_VIEW_USAGE = """usage: live_view [--help] [--ros-args -p NAME:=VALUE ...]

Serve the suite's topics to the Foxglove app (Foxglove WebSocket protocol).

ROS parameters (-p NAME:=VALUE):
  port                WebSocket port (default 8765; 0: any free port)
  host                address to listen on (default 127.0.0.1: this machine only)
  topics              topics to serve (default: gait reference, leg state, excitation,
                      delivered stimulation, stimulator status, controller diagnostics)
  discovery_period_s  how often topics not served yet are looked for, s (default 0.5)

In the Foxglove app: Open connection -> Foxglove WebSocket -> ws://localhost:8765, then
Layouts -> Import from file -> config/foxglove/fes_clinician_layout.json.
"""


def main(args=None):
    """Console script ``live_view``: serve until a stop signal (exit 0)."""
    argv = sys.argv if args is None else args
    if any(a in ('-h', '--help') for a in split_ros_args(argv)[0]):
        print(LIVE_VIEW_USAGE, end='')
        return 0
    return run_node_main('live_view', LiveViewNode, split_ros_args(argv)[1],
                         finish=lambda node, _stop: node.stop_server(),
                         errors=((RuntimeError, 1),), realtime=False)


if __name__ == '__main__':
    sys.exit(main())
