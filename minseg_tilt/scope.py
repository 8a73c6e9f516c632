"""
``scope``: a live scope in the browser for the estimators, with their parameters as controls.

Serves a page (NiceGUI: its Vue, Quasar and ECharts come with the package, nothing from the
internet) that plots every ``tilt/*`` topic in degrees and the rates and accelerations of
``imu/data_raw``, scrolling; makes a slider and an entry for each estimator parameter from
its descriptor, set with the parameter service; and has buttons for ``~/reset``,
``calibrate`` and ``record``, with ``/diagnostics`` as coloured status.
"""

import argparse
import queue
import sys
import threading

from minseg_tilt.scope_address import DEFAULT_HOST, DEFAULT_PORT, is_loopback, port_problem
from minseg_tilt.scope_jobs import Calibrator
from minseg_tilt.scope_node import ScopeNode
from minseg_tilt.scope_page import build
from minseg_tilt.spin import command_arguments, init_ros
from nicegui import app, ui
import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

SPIN_TIMEOUT = 0.1  # s: this rclpy's EventsExecutor busy-loops when spun without a timeout


class RosThread:
    """Spin an executor on a thread of its own; nodes are added and removed between spins."""

    def __init__(self, executor: Executor) -> None:
        self.executor = executor
        self._logger = rclpy.logging.get_logger('scope')
        self._requests: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='scope-ros', daemon=True)

    def start(self) -> None:
        """Start spinning."""
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.executor.context.ok():
            while not self._requests.empty():
                change, node, done = self._requests.get()
                if change == 'add':
                    self.executor.add_node(node)
                else:
                    self.executor.remove_node(node)
                done.set()
            try:
                self.executor.spin_once(timeout_sec=SPIN_TIMEOUT)
            except ExternalShutdownException:
                return
            except Exception as error:  # noqa: BLE001 - one callback's fault must not end spinning
                self._logger.error(f'a callback failed: {type(error).__name__}: {error}')

    def _request(self, change: str, node: Node) -> None:
        done = threading.Event()
        self._requests.put((change, node, done))
        while not done.wait(0.05):
            if not self._thread.is_alive():
                return

    def add_node(self, node: Node) -> None:
        """Spin ``node`` too (returns once it is added)."""
        self._request('add', node)

    def remove_node(self, node: Node) -> None:
        """Stop spinning ``node`` (returns once it is removed)."""
        self._request('remove', node)

    def stop(self) -> None:
        """Stop spinning and wait for the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)


def parse_arguments(args: list[str]) -> argparse.Namespace:
    """Return the command line options (ROS arguments removed)."""
    parser = argparse.ArgumentParser(prog='scope', description=__doc__.strip().splitlines()[0])
    parser.add_argument('--host', default=DEFAULT_HOST,
                        help=f'address to serve on (default {DEFAULT_HOST}, this machine only)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'TCP port (default {DEFAULT_PORT})')
    parser.add_argument('--namespace', default='',
                        help='only the estimators and topics under this namespace, e.g. '
                        '/robot1 (default: every namespace)')
    options = parser.parse_args(args)
    if not 1 <= options.port <= 65535:
        parser.error(f'--port must be in 1 ... 65535, got {options.port}')
    if options.namespace and not options.namespace.startswith('/'):
        options.namespace = '/' + options.namespace
    return options


def main(args: list[str] | None = None) -> None:
    """Serve the scope until Ctrl-C."""
    argv = ['scope', *(sys.argv[1:] if args is None else args)]
    options = parse_arguments(command_arguments(argv, 'scope')[1:])
    problem = port_problem(options.host, options.port)
    if problem is not None:
        hint = 'choose another with --port' if problem.startswith('cannot serve') else \
            'check --host'
        print(f'scope: {problem} ({hint})', file=sys.stderr)
        sys.exit(2)
    if not is_loopback(options.host):
        print(f'scope: WARNING: serving on {options.host}: anyone who can reach this address '
              'on that network can see the robot and change its parameters', file=sys.stderr)

    init_ros(argv, 'scope')
    node = ScopeNode(options.namespace)
    ros = RosThread(EventsExecutor())
    ros.executor.add_node(node)
    ros.start()
    calibrator = Calibrator(ros.add_node, ros.remove_node, options.namespace)
    recordings: dict = {}
    ros_args = ['-r', f'__ns:={options.namespace}'] if options.namespace else []
    shown_host = f'[{options.host}]' if ':' in options.host else options.host
    print(f'scope: serving http://{shown_host}:{options.port}/ ; Ctrl-C to stop', flush=True)

    @ui.page('/')
    def index() -> None:
        build(node, calibrator, recordings, ros_args)

    def stop_recording() -> None:
        recording = recordings.get('current')
        if recording is not None and recording.running:
            recording.stop()
            print(f'scope: recording stopped: {recording.path}', flush=True)
    app.on_shutdown(stop_recording)
    try:
        ui.run(host=options.host, port=options.port, title='minseg_tilt scope', reload=False,
               show=False, show_welcome_message=False, uvicorn_logging_level='warning',
               favicon='📈')
    except KeyboardInterrupt:
        pass
    finally:
        stop_recording()
        ros.stop()
        ros.executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
