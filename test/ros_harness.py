"""In-process ROS for tests: a private Context, an executor thread, probes and waits."""

import queue
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data, QoSProfile


class RosHarness:
    """Nodes of one test in a private Context, spun on a background thread."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: list[Node] = []
        self.probe = self.add(Node('test_probe', context=self.context))
        self._closing = threading.Event()
        self._doomed: queue.SimpleQueue = queue.SimpleQueue()  # (node, done, failure)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok() and not self._closing.is_set():
            while not self._doomed.empty():   # between two spins: the executor waits on none
                node, done, failure = self._doomed.get()
                try:
                    self._destroy(node)
                except Exception as error:  # noqa: BLE001 - handed to the caller of destroy
                    failure.append(error)
                done.set()
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context went down under us
                if self.context.ok():
                    raise

    def destroy(self, node: Node) -> None:
        """Take ``node`` out of the graph now (a node that goes away), between two spins."""
        done, failure = threading.Event(), []
        self._doomed.put((node, done, failure))
        assert done.wait(10.0), f'the spin thread did not take {node.get_name()} away'
        if failure:
            raise failure[0]

    def _destroy(self, node: Node) -> None:
        self.executor.remove_node(node)
        self._nodes.remove(node)
        node.destroy_node()

    def add(self, node: Node) -> Node:
        """Spin ``node`` (made with ``context=harness.context``) and destroy it at the end."""
        self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def start(self, node_class, **kwargs) -> Node:
        """Construct ``node_class(context=..., **kwargs)`` and spin it."""
        return self.add(node_class(context=self.context, **kwargs))

    def collect(self, msg_type, topic: str, qos=None) -> list:
        """Subscribe the probe to ``topic``; return the list the messages are appended to."""
        received: list = []
        self.probe.create_subscription(msg_type, topic, received.append,
                                       qos if qos is not None else QoSProfile(depth=1000))
        return received

    def publisher(self, msg_type, topic: str, qos=qos_profile_sensor_data):
        """Return a probe publisher on ``topic``."""
        return self.probe.create_publisher(msg_type, topic, qos)

    def set_parameters(self, node_name: str, parameters: list[Parameter], timeout=10.0):
        """Set parameters through the node's parameter service, as ``ros2 param set`` does."""
        client = AsyncParameterClient(self.probe, node_name)
        assert client.wait_for_services(timeout_sec=timeout), f'no parameter service {node_name}'
        future = client.set_parameters(parameters)
        assert wait_for(future.done, timeout), 'set_parameters timed out'
        return future.result().results

    def get_parameters(self, node_name: str, names: list[str], timeout=10.0) -> list:
        """Get parameter values through the node's parameter service."""
        client = AsyncParameterClient(self.probe, node_name)
        assert client.wait_for_services(timeout_sec=timeout)
        future = client.get_parameters(names)
        assert wait_for(future.done, timeout), 'get_parameters timed out'
        return [rclpy.parameter.parameter_value_to_python(v) for v in future.result().values]

    def call(self, srv_type, name: str, request, timeout=10.0):
        """Call a service and return its response."""
        client = self.probe.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f'no service {name}'
        future = client.call_async(request)
        assert wait_for(future.done, timeout), f'{name} timed out'
        return future.result()

    def close(self) -> None:
        """Stop spinning, then destroy every node and shut the context down."""
        self._closing.set()   # an executor must not lose a node while it waits on it
        self._thread.join(timeout=5.0)
        assert not self._thread.is_alive(), 'the spin thread is stuck in a callback'
        for node in reversed(list(self._nodes)):
            self._destroy(node)
        self.context.try_shutdown()
        self.executor.shutdown()


def wait_for(predicate, timeout: float = 10.0, period: float = 0.01) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` s pass; return its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())
