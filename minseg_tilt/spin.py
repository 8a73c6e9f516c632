"""Run nodes the Jazzy way: clean Ctrl-C, a clear message instead of a traceback."""

from collections.abc import Callable, Sequence
import re
import signal
import sys
import threading
from typing import NoReturn

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

# The EventsExecutor of this rclpy build busy-loops when spun without a timeout.
SPIN_TIMEOUT = 0.1  # s

START_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException,
                ParameterException, ValueError)


def init_ros(args: list[str] | None, program: str) -> None:
    """
    Initialise rclpy with the command line ``args`` (without its signal handlers).

    When rcl refuses the arguments (a ``--params-file`` that is missing or not YAML, a
    malformed ``--ros-args`` item) print one line naming ``program`` and exit with status 2.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:
        _refuse(program, error)


def command_arguments(argv: list[str], program: str) -> list[str]:
    """Return ``argv`` without its ROS arguments; refused as by :func:`init_ros`."""
    try:
        return remove_ros_args(argv)
    except RCLError as error:
        _refuse(program, error)


def _refuse(program: str, error: RCLError) -> NoReturn:
    reason = re.sub(r', at \S+:\d+', '', str(error))   # rcl's C source locations
    print(f'{program}: cannot start: {reason}', file=sys.stderr)
    sys.exit(2)


def spin_nodes(make_nodes: Callable[[], Sequence[Node]], args: list[str] | None = None) -> int:
    """
    Start the nodes ``make_nodes()`` returns in one EventsExecutor and spin until shutdown.

    Return the process exit code: 0 after Ctrl-C or shutdown, 2 when a node refuses to
    start (a bad parameter value, e.g. from ``--params-file``), with the reason on stderr;
    arguments rcl refuses exit with 2 too (:func:`init_ros`).
    SIGINT and SIGTERM only set a flag the spin loop checks every SPIN_TIMEOUT s: raised
    as KeyboardInterrupt inside a callback, the executor would log it as a callback failure.
    """
    init_ros(args, 'minseg_tilt')
    stop = threading.Event()
    previous = {signum: signal.signal(signum, lambda *_: stop.set())
                for signum in (signal.SIGINT, signal.SIGTERM)}
    nodes: list[Node] = []
    executor = None
    try:
        try:
            nodes = list(make_nodes())
        except START_ERRORS as error:
            print(f'minseg_tilt: cannot start: {error}', file=sys.stderr)
            return 2
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    except ExternalShutdownException:
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0


def main_for(factory: Callable[[], Node]) -> Callable[[list[str] | None], None]:
    """Return a console-script ``main(args=None)`` that spins one node."""
    def main(args: list[str] | None = None) -> None:
        sys.exit(spin_nodes(lambda: [factory()], args))
    return main
