"""
The scope's ROS side: finds the estimators, keeps their streams for the screen, sets them.

:class:`ScopeNode` looks at the ROS graph every second. Every ``tilt/*`` topic
(std_msgs/Float64, rad) and every ``imu/data_raw`` (sensor_msgs/Imu) it finds is subscribed
and kept as min/max buckets (:mod:`minseg_tilt.core.scope_traces`), so a 1 kHz stream costs
one bucket update per sample and the page gets a few hundred points per window. A node
that offers ``~/reset`` (std_srvs/Trigger) and the parameter services is an estimator: its
parameters are read with their descriptors, set with SetParameters and followed on
``/parameter_events``. ``/diagnostics`` keeps each status's latest level and message.

Every method the page calls returns at once; the ones that ask a node return a
``concurrent.futures.Future`` completed from the executor's thread (unless the page stopped
waiting and cancelled it).
"""

from concurrent.futures import Future
import dataclasses
import math
import struct
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from minseg_tilt.core.scope_traces import median_interval, Trace
from minseg_tilt.estimator_node import imu_sample
from minseg_tilt.scope_controls import Control, control_for, python_value
import numpy as np
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import (qos_profile_parameter_events, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

DISCOVERY_PERIOD = 1.0  # s between looks at the graph
SERVICE_TIMEOUT = 5.0  # s a parameter or reset call may take
IMU_CHANNELS = (('gyro x', 'deg/s'), ('gyro y', 'deg/s'), ('gyro z', 'deg/s'),
                ('accel x', 'm/s^2'), ('accel y', 'm/s^2'), ('accel z', 'm/s^2'))
STAMPS_KEPT = 200  # imu stamps kept to measure the sample time
# Best effort takes reliable publishers and best-effort ones alike, and asks a publisher for
# no resends: a viewer falling behind costs the estimators nothing.
VIEWER_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
ROS_OWN_PARAMETERS = ('use_sim_time', 'start_type_description_service')  # not the node's


_DOUBLE = {b'\x00\x01': struct.Struct('<d'), b'\x00\x00': struct.Struct('>d')}  # CDR LE, BE


def float64_value(data: bytes) -> float:
    """
    Return the value of a serialized std_msgs/Float64.

    Plain CDR is a 4-byte encapsulation header and the double: reading it takes a tenth of
    the time of building the message (0.5 against 5 us here); another encoding is
    deserialized.
    """
    double = _DOUBLE.get(bytes(data[:2]))
    if double is None or len(data) < 12:
        return deserialize_message(data, Float64).data
    return double.unpack_from(data, 4)[0]


def complete(done: Future, result: Any) -> None:
    """Give ``done`` its result, unless whoever waited for it cancelled it meanwhile."""
    if done.set_running_or_notify_cancel():
        done.set_result(result)


def is_tilt_topic(topic: str) -> bool:
    """Return whether ``topic`` is ``<namespace>/tilt/<name>``: an angle (not e.g. a bias)."""
    parent, _, leaf = topic.rpartition('/')
    return bool(leaf) and (parent == '/tilt' or parent.endswith('/tilt'))


@dataclasses.dataclass
class Diagnostic:
    """The latest status of one ``/diagnostics`` name: level 0 OK, 1 WARN, 2 ERROR, 3 STALE."""

    name: str
    level: int
    message: str
    hardware_id: str
    received: float  # time.monotonic() of its arrival


@dataclasses.dataclass
class SetResult:
    """What a node made of a set: whether it took the value, its reason, the value it kept."""

    successful: bool
    reason: str
    value: Any


class Estimator:
    """One estimator node: its parameters (controls and values) and its clients."""

    def __init__(self, node: Node, name: str) -> None:
        self.name = name  # fully qualified
        self.parameters = AsyncParameterClient(node, name)
        self.reset = node.create_client(Trigger, name + '/reset')
        self.controls: dict[str, Control] = {}
        self.values: dict[str, Any] = {}
        self.loaded = False  # descriptors and values read
        self.loading_since: float | None = None  # time.monotonic() of the load's start
        self.present = True  # in the graph at the last look
        self.version = 0  # bumped on every value change, for the page to refresh
        self.loads = 0  # bumped on every completed load, for the page to rebuild the controls

    @property
    def loading(self) -> bool:
        """Return whether a load runs (one without an answer for SERVICE_TIMEOUT s is lost)."""
        return (self.loading_since is not None
                and time.monotonic() - self.loading_since < SERVICE_TIMEOUT)


class ScopeNode(Node):
    """Discover, subscribe and keep; see the module docstring."""

    def __init__(self, namespace_filter: str = '', **kwargs) -> None:
        super().__init__('scope', **kwargs)
        self.namespace_filter = namespace_filter.rstrip('/')
        self.start = time.monotonic()
        self._lock = threading.Lock()
        self.traces: dict[str, Trace] = {}  # 'tilt/...' and '<imu topic> gyro x' etc.
        self.units: dict[str, str] = {}
        self.imu_topics: list[str] = []
        self.tilt_topics: list[str] = []
        self._stamps: dict[str, list[float]] = {}
        self.estimators: dict[str, Estimator] = {}
        self.diagnostics: dict[str, Diagnostic] = {}
        self._subscribed: set[str] = set()
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 QoSProfile(depth=100))
        self.create_subscription(ParameterEvent, '/parameter_events', self._on_parameter_event,
                                 qos_profile_parameter_events)
        self.create_timer(DISCOVERY_PERIOD, self.discover)
        self.discover()

    # -- the graph ---------------------------------------------------------------------------

    def in_scope(self, name: str) -> bool:
        """Return whether a fully qualified topic or node name is in the namespace looked at."""
        return not self.namespace_filter or name.startswith(self.namespace_filter + '/')

    def discover(self) -> None:
        """Subscribe to new ``tilt/*`` and ``imu/data_raw`` topics; find new estimators."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subscribed or not self.in_scope(topic):
                continue
            if 'std_msgs/msg/Float64' in types and is_tilt_topic(topic):
                self._subscribe_tilt(topic)
            elif 'sensor_msgs/msg/Imu' in types and topic.endswith('/imu/data_raw'):
                self._subscribe_imu(topic)
        own = self.get_fully_qualified_name()
        running = set()
        for name, namespace in self.get_node_names_and_namespaces():
            full = namespace.rstrip('/') + '/' + name
            running.add(full)
            if full == own or not self.in_scope(full):
                continue
            estimator = self.estimators.get(full)
            if estimator is None and self._offers_reset(name, namespace, full):
                estimator = self.estimators[full] = Estimator(self, full)
            if estimator is not None and not (estimator.loaded or estimator.loading):
                self._load(estimator)
        for name, estimator in self.estimators.items():
            present = name in running
            if present and not estimator.present:  # back, perhaps another process: read again
                estimator.loaded = False
            estimator.present = present

    def _offers_reset(self, name: str, namespace: str, full: str) -> bool:
        try:
            services = dict(self.get_service_names_and_types_by_node(name, namespace))
        except Exception:  # noqa: BLE001 - the node left the graph between the two calls
            return False
        return ('std_srvs/srv/Trigger' in services.get(full + '/reset', ())
                and full + '/describe_parameters' in services)

    def _subscribe_tilt(self, topic: str) -> None:
        with self._lock:
            trace = self.traces[topic] = Trace()
            self.units[topic] = 'deg'
            self.tilt_topics.append(topic)
        self._subscribed.add(topic)

        def keep(data: bytes) -> None:
            now = time.monotonic() - self.start
            value = float64_value(data)
            with self._lock:
                trace.add(now, math.degrees(value))
        self.create_subscription(Float64, topic, keep, VIEWER_QOS, raw=True)

    def _subscribe_imu(self, topic: str) -> None:
        names = [f'{topic} {channel}' for channel, _ in IMU_CHANNELS]
        with self._lock:
            traces = [self.traces.setdefault(name, Trace()) for name in names]
            for name, (_, unit) in zip(names, IMU_CHANNELS):
                self.units[name] = unit
            self.imu_topics.append(topic)
            stamps = self._stamps[topic] = []
        self._subscribed.add(topic)
        to_deg = 180.0 / math.pi

        def keep(data: bytes) -> None:
            stamp, gyro, accel = imu_sample(data)
            now = time.monotonic() - self.start
            with self._lock:
                for k in range(3):
                    traces[k].add(now, gyro[k] * to_deg)
                    traces[k + 3].add(now, accel[k])
                stamps.append(stamp)
                if len(stamps) > 2 * STAMPS_KEPT:
                    del stamps[:STAMPS_KEPT]
        self.create_subscription(Imu, topic, keep, qos_profile_sensor_data, raw=True)

    # -- what the page reads -----------------------------------------------------------------

    def now(self) -> float:
        """Return the scope's clock (s since it started), the time axis of every trace."""
        return time.monotonic() - self.start

    def render(self, names: list[str], window: float) -> dict[str, list]:
        """Return each named trace's last ``window`` s as [[t - now, value], ...] (t in s)."""
        now = self.now()
        with self._lock:  # copy under the lock, the samples keep coming meanwhile
            copies = {name: self.traces[name].snapshot() for name in names
                      if name in self.traces}
        rendered = {name: copy.render(now, window) for name, copy in copies.items()}
        for points in rendered.values():
            for point in points:
                point[0] = round(point[0] - now, 4)
        return rendered

    def trace_summary(self) -> dict[str, tuple[int, float]]:
        """Return each trace's sample count and latest value."""
        with self._lock:
            return {name: (trace.count, trace.last) for name, trace in self.traces.items()}

    def measured_sample_time(self) -> float:
        """Return the median spacing (s) of the first ``imu/data_raw``'s stamps, or NaN."""
        with self._lock:
            stamps = next((list(s[-STAMPS_KEPT:]) for s in self._stamps.values() if s), [])
        return median_interval(np.array(stamps))

    # -- diagnostics ---------------------------------------------------------------------------

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with self._lock:
            for status in msg.status:
                self.diagnostics[status.name] = Diagnostic(
                    status.name, int.from_bytes(status.level, 'little')
                    if isinstance(status.level, bytes) else int(status.level),
                    status.message, status.hardware_id, now)

    def diagnostic_list(self) -> list[Diagnostic]:
        """Return the latest status of every name, sorted by name."""
        with self._lock:
            return [self.diagnostics[name] for name in sorted(self.diagnostics)]

    # -- parameters ------------------------------------------------------------------------------

    def _load(self, estimator: Estimator) -> None:
        """Read the parameter names, then their descriptors and values (chained callbacks)."""
        if not estimator.parameters.services_are_ready():
            return
        estimator.loading_since = started = time.monotonic()

        def failed() -> None:
            if estimator.loading_since == started:
                estimator.loading_since = None  # the next discovery tries again

        def listed(future) -> None:
            result = future.result()
            if result is None:
                return failed()
            names = [n for n in result.result.names if n not in ROS_OWN_PARAMETERS]
            estimator.parameters.describe_parameters(
                names, callback=lambda f: described(names, f))

        def described(names, future) -> None:
            result = future.result()
            if result is None:
                return failed()
            descriptors = result.descriptors
            estimator.parameters.get_parameters(
                names, callback=lambda f: got(names, descriptors, f))

        def got(names, descriptors, future) -> None:
            result = future.result()
            if result is None:
                return failed()
            with self._lock:
                estimator.controls, estimator.values = {}, {}  # a restarted node may differ
                for name, descriptor, value in zip(names, descriptors, result.values):
                    descriptor.name = name
                    estimator.controls[name] = control_for(descriptor, value.type)
                    estimator.values[name] = python_value(value)
                estimator.loaded, estimator.loading_since = True, None
                estimator.version += 1
                estimator.loads += 1

        estimator.parameters.list_parameters(callback=listed)

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        estimator = self.estimators.get(event.node)
        if estimator is None or not estimator.loaded:
            return
        with self._lock:
            for parameter in (*event.new_parameters, *event.changed_parameters):
                if parameter.name in estimator.controls:
                    estimator.values[parameter.name] = python_value(parameter.value)
            estimator.version += 1

    def estimator_list(self) -> list[Estimator]:
        """Return the estimators whose parameters are read, by name."""
        return [self.estimators[name] for name in sorted(self.estimators)
                if self.estimators[name].loaded]

    def value(self, estimator: Estimator, name: str) -> Any:
        """Return the value the scope last saw on the node."""
        with self._lock:
            return estimator.values.get(name)

    def set_parameter(self, estimator: Estimator, name: str, value: Any) -> Future:
        """
        Set one parameter through the node's SetParameters service.

        The future gives a :class:`SetResult`: the node's verdict and reason, and the value
        the node holds afterwards (read back, so a refused value is replaced by the kept one).
        """
        done: Future = Future()
        try:
            value = estimator.controls[name].coerce(value)
        except (TypeError, ValueError) as error:
            done.set_result(SetResult(False, str(error), self.value(estimator, name)))
            return done

        def set_done(future) -> None:
            response = future.result()
            if response is None:
                complete(done, SetResult(False, 'no answer from the node',
                                         self.value(estimator, name)))
                return
            result = response.results[0]
            estimator.parameters.get_parameters(
                [name], callback=lambda f: read_back(result, f))

        def read_back(result, future) -> None:
            response = future.result()
            kept = (python_value(response.values[0]) if response is not None
                    else self.value(estimator, name))
            with self._lock:
                estimator.values[name] = kept
                estimator.version += 1
            complete(done, SetResult(result.successful, result.reason, kept))

        estimator.parameters.set_parameters([Parameter(name, value=value)], callback=set_done)
        return done

    def reset(self, estimator: Estimator) -> Future:
        """Call the estimator's ``~/reset``; the future gives (success, message)."""
        done: Future = Future()
        if not estimator.reset.service_is_ready():
            done.set_result((False, f'{estimator.name}/reset is not available'))
            return done

        def answered(future) -> None:
            response = future.result()
            complete(done, (False, 'no answer') if response is None
                     else (response.success, response.message))
        estimator.reset.call_async(Trigger.Request()).add_done_callback(answered)
        return done
