"""
The scope's two long jobs: a recording (the ``record`` command) and a calibration.

A recording runs ``python -m minseg_tilt.record -o PATH`` as a process of its own and is
stopped with SIGINT, as Ctrl-C stops it in a terminal, so the bag is closed the way the
command closes it. A calibration is the ``calibrate`` command's measurement
(:class:`minseg_tilt.calibrate.CalibrateNode` and :func:`minseg_tilt.core.calibration.calibrate`)
on a node added to the scope's executor for the time it listens.
"""

from collections import deque
import dataclasses
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
from typing import Callable

from minseg_tilt.calibrate import CalibrateNode, Change, describe_changes, report
from minseg_tilt.core.calibration import (calibrate, Calibration, CalibrationError,
                                          CalibrationLimits)
from minseg_tilt.core.scaling import accel_counts_per_m_s2, gyro_counts_per_rad_s
from rclpy.node import Node

STOP_TIMEOUT = 10.0  # s a recorder has to close its bag after SIGINT
LINES_KEPT = 100  # of the recorder's output
GYRO_FULL_SCALE_DPS = 250  # the driver's defaults, to show the calibration in counts too
ACCEL_FULL_SCALE_G = 4


class Recording:
    """One ``record`` process: its bag path, its last progress line, its end."""

    def __init__(self, path: pathlib.Path, ros_args: list[str] | None = None) -> None:
        self.path = path.resolve()
        self.lines: deque[str] = deque(maxlen=LINES_KEPT)  # progress, then the summary
        self._process = subprocess.Popen(
            [sys.executable, '-m', 'minseg_tilt.record', '-o', str(self.path),
             *(['--ros-args', *ros_args] if ros_args else [])],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            cwd=self.path.parent, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        text = ''
        stream = self._process.stdout
        while chunk := stream.read1(4096):
            text += chunk.decode(errors='replace')
            *complete, text = text.replace('\r', '\n').split('\n')
            self.lines.extend(line.strip() for line in complete if line.strip())
        if text.strip():
            self.lines.append(text.strip())

    @property
    def running(self) -> bool:
        """Return whether the recorder still runs."""
        return self._process.poll() is None

    @property
    def status(self) -> str:
        """Return the recorder's progress line, or once it ended what it said at the end."""
        if not self.lines:
            return 'starting'
        if self.running:
            return self.lines[-1]
        ending = [line for line in self.lines
                  if line.startswith('record:') and ' writing ' not in line]
        return '; '.join(ending) or self.lines[-1]

    def stop(self) -> int:
        """Stop the recorder like Ctrl-C (SIGINT), wait for it, and return its exit code."""
        if self.running:
            self._process.send_signal(signal.SIGINT)
        try:
            code = self._process.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            self._process.kill()
            code = self._process.wait()
        self._reader.join(timeout=2.0)
        return code


def default_bag_path(directory: str | os.PathLike = '.') -> pathlib.Path:
    """Return a new bag folder name in ``directory``, like ``record``'s default."""
    stamp = time.strftime('%Y_%m_%d-%H_%M_%S')
    return pathlib.Path(directory) / f'minseg_tilt_{stamp}'


def bag_path_problem(path: pathlib.Path) -> str | None:
    """Return why ``record`` cannot make the bag folder ``path``, or None when it can."""
    if path.exists():
        return f'{path} exists already; choose another folder'
    if not path.parent.is_dir():
        return f'{path.parent} is not a folder; choose a bag folder in one'
    return None


@dataclasses.dataclass
class CalibrationState:
    """Where a calibration is: listening (with progress), measured, refused or applied."""

    phase: str = 'idle'  # idle, listening, measured, refused, applied
    progress: float = 0.0  # 0 ... 1 of the listening time
    samples: int = 0
    text: str = ''  # the values (report) or the reason it was refused
    calibration: Calibration | None = None
    changes: list[Change] = dataclasses.field(default_factory=list)


class Calibrator:
    """Measure with a CalibrateNode on the scope's executor; apply the values on a click."""

    def __init__(self, add_node: Callable[[Node], None], remove_node: Callable[[Node], None],
                 namespace: str = '', **node_kwargs) -> None:
        """
        Use ``add_node(node)``/``remove_node(node)`` to spin the node while it listens.

        ``node_kwargs`` go to the node (e.g. ``context``).
        """
        self._add, self._remove = add_node, remove_node
        self._namespace, self._node_kwargs = namespace, node_kwargs
        self.state = CalibrationState()
        self._node: CalibrateNode | None = None
        self._gyro_scale = gyro_counts_per_rad_s(GYRO_FULL_SCALE_DPS)
        self._accel_scale = accel_counts_per_m_s2(ACCEL_FULL_SCALE_G)

    @property
    def busy(self) -> bool:
        """Return whether a measurement runs."""
        return self.state.phase == 'listening'

    def measure(self, duration: float, first_sample_wait: float = 5.0,
                min_samples: int = 100) -> CalibrationState:
        """Listen for ``duration`` s (blocking: call it on a worker thread) and measure."""
        if self._node is not None:  # a measurement not applied: its node goes
            self._node.destroy_node()
            self._node = None
        self.state = CalibrationState(phase='listening')
        node = _CalibrateNode(self._namespace, **self._node_kwargs)
        self._add(node)
        listened = threading.Event()
        watcher = threading.Thread(target=self._watch, args=(node, duration, listened),
                                   daemon=True)
        watcher.start()
        listening = True
        try:
            t, gyro, accel = node.listen(duration, first_sample_wait)
            listening = False
        finally:
            listened.set()
            self._remove(node)
            watcher.join()
            if listening:  # listen raised: nothing measured, the node goes
                node.destroy_node()
                self.state = CalibrationState()
        try:
            calibration = calibrate(t, gyro, accel, gyro_counts_per_unit=self._gyro_scale,
                                    accel_counts_per_unit=self._accel_scale,
                                    limits=CalibrationLimits(min_samples=min_samples))
        except CalibrationError as error:
            self.state = CalibrationState('refused', 1.0, t.size, f'refused: {error}')
            node.destroy_node()
            return self.state
        self._node = node
        self.state = CalibrationState('measured', 1.0, t.size,
                                      report(calibration, self._gyro_scale, self._accel_scale),
                                      calibration)
        return self.state

    def _watch(self, node: CalibrateNode, duration: float, listened: threading.Event) -> None:
        first = None
        while not listened.wait(0.1):
            count = node.sample_count
            if count and first is None:
                first = time.monotonic()
            self.state.samples = count
            if first is not None:
                self.state.progress = min((time.monotonic() - first) / duration, 1.0)

    def apply(self) -> CalibrationState:
        """Set the measured values on every running estimator (blocking: a worker thread)."""
        node = self._node
        if self.state.phase != 'measured' or node is None:
            return self.state
        self._add(node)
        try:
            changes = node.apply(self.state.calibration.parameters())
        finally:
            self._remove(node)
            node.destroy_node()
            self._node = None
        self.state.changes = changes
        self.state.phase = 'applied'
        self.state.text += '\n' + describe_changes(changes, self._gyro_scale, self._accel_scale)
        return self.state


class _CalibrateNode(CalibrateNode):
    """``calibrate``'s node, in the scope's namespace, setting only the nodes in it."""

    def __init__(self, namespace: str, **kwargs) -> None:
        super().__init__(**({'namespace': namespace} if namespace else {}), **kwargs)
        self._prefix = namespace.rstrip('/') + '/' if namespace else ''

    def targets(self) -> list[str]:
        """Return the other running nodes in the namespace (all of them without one)."""
        return [name for name in super().targets() if name.startswith(self._prefix)]
