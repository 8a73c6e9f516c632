"""Run nodes the Jazzy way: clean Ctrl-C, a clear message instead of a traceback."""

from collections.abc import Callable, Sequence
import signal
import sys
import threading

import rclpy
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

# The EventsExecutor of this rclpy build busy-loops when spun without a timeout.
SPIN_TIMEOUT = 0.1  # s

START_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException,
                ParameterException, ValueError)


def spin_nodes(make_nodes: Callable[[], Sequence[Node]], args: list[str] | None = None) -> int:
    """
    Start the nodes ``make_nodes()`` returns in one EventsExecutor and spin until shutdown.

    Return the process exit code: 0 after Ctrl-C or shutdown, 2 when a node refuses to
    start (a bad parameter value, e.g. from ``--params-file``), with the reason on stderr.
    SIGINT and SIGTERM only set a flag the spin loop checks every SPIN_TIMEOUT s: raised
    as KeyboardInterrupt inside a callback, the executor would log it as a callback failure.
    """
    stop = threading.Event()
    previous = {signum: signal.signal(signum, lambda *_: stop.set())
                for signum in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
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
