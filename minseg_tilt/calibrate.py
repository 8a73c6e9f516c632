"""
``calibrate``: measure the gyro bias and accelerometer offsets of a still, flat MinSeg.

Listens to ``imu/data_raw`` for ``--duration`` s while the robot lies flat with the battery
holder down (lab Tasks 2, 3 and 11), measures the bias, offsets and noise of each axis
(:mod:`minseg_tilt.core.calibration`), sets ``gyro_bias``, ``accel_bias_y`` and
``accel_bias_z`` on every running node that has them (the SetParameters service call that
``ros2 param set`` makes) and writes a YAML file for ``--ros-args --params-file``.
"""

import argparse
from dataclasses import dataclass
import datetime
import math
import os
import sys
import threading
import time
from typing import TextIO

from minseg_tilt.core.calibration import (calibrate, Calibration, CalibrationError,
                                          CalibrationLimits)
from minseg_tilt.core.scaling import (accel_counts_per_m_s2, ACCEL_FULL_SCALES_G,
                                      gyro_counts_per_rad_s, GYRO_FULL_SCALES_DPS)
from minseg_tilt.estimator_node import seconds
from minseg_tilt.spin import command_arguments, init_ros
import numpy as np
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data
from rclpy.task import Future
from sensor_msgs.msg import Imu

PARAMETER_NAMES = ('gyro_bias', 'accel_bias_y', 'accel_bias_z')
SERVICE_TIMEOUT = 2.0  # s to wait for a node's parameter services
FIRST_SAMPLE_WAIT = 5.0  # s to wait for the first sample (DDS discovery)
DEFAULT_OUTPUT = 'minseg_tilt_calibration.yaml'


@dataclass(frozen=True)
class Change:
    """One parameter set on one node: old and new value, and whether the node took it."""

    node: str
    name: str
    old: float
    new: float
    successful: bool
    reason: str = ''


def wait(future: Future, timeout: float) -> bool:
    """Wait up to ``timeout`` s for a future that another thread's executor completes."""
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    return future.done()


class CalibrateNode(Node):
    """Keep every ``imu/data_raw`` sample; set the calibration on the estimator nodes."""

    def __init__(self, **kwargs) -> None:
        super().__init__('calibrate', **kwargs)
        self._lock = threading.Lock()
        self._samples: list[tuple[float, tuple, tuple]] = []
        self.collecting = False
        self.create_subscription(Imu, 'imu/data_raw', self._on_imu, qos_profile_sensor_data)

    def _on_imu(self, msg: Imu) -> None:
        if self.collecting:
            w, a = msg.angular_velocity, msg.linear_acceleration
            with self._lock:
                self._samples.append((seconds(msg.header.stamp), (w.x, w.y, w.z),
                                      (a.x, a.y, a.z)))

    @property
    def sample_count(self) -> int:
        """Return the number of samples kept so far."""
        with self._lock:
            return len(self._samples)

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the kept samples: t (s), gyro (rad/s) and accel (m/s²), (N,), (N, 3)."""
        with self._lock:
            rows = list(self._samples)
        t = np.array([row[0] for row in rows], dtype=float)
        gyro = np.array([row[1] for row in rows], dtype=float).reshape(-1, 3)
        accel = np.array([row[2] for row in rows], dtype=float).reshape(-1, 3)
        return t, gyro, accel

    def listen(self, duration: float, first_sample_wait: float = FIRST_SAMPLE_WAIT
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Collect samples for ``duration`` s from the first one and return them.

        An executor on another thread spins this node. Waits up to ``first_sample_wait`` s
        for the first sample (discovering the driver takes a moment).
        """
        with self._lock:
            self._samples.clear()
        self.collecting = True
        try:
            deadline = time.monotonic() + first_sample_wait
            while self.sample_count == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            if self.sample_count:
                time.sleep(duration)
        finally:
            self.collecting = False
        return self.samples()

    def targets(self) -> list[str]:
        """Return the full names of the other running nodes."""
        names = []
        for name, namespace in self.get_node_names_and_namespaces():
            full = namespace.rstrip('/') + '/' + name
            if full != self.get_fully_qualified_name():
                names.append(full)
        return sorted(set(names))

    def apply(self, values: dict[str, float], timeout: float = SERVICE_TIMEOUT
              ) -> list[Change]:
        """Set ``values`` on every running node that declares all of them; return the changes."""
        changes = []
        names = list(values)
        for target in self.targets():
            client = AsyncParameterClient(self, target)
            if not client.wait_for_services(timeout_sec=timeout):
                continue
            future = client.get_parameters(names)
            if not wait(future, timeout) or future.result() is None:
                continue
            current = future.result().values
            if len(current) != len(names) or any(
                    v.type != ParameterType.PARAMETER_DOUBLE for v in current):
                continue
            parameters = [Parameter(name, Parameter.Type.DOUBLE, float(values[name]))
                          for name in names]
            future = client.set_parameters(parameters)
            done = wait(future, timeout) and future.result() is not None
            results = future.result().results if done else []
            for k, name in enumerate(names):
                ok = done and results[k].successful
                reason = results[k].reason if done else 'no answer from the node'
                changes.append(Change(target, name, current[k].double_value, values[name],
                                      ok, '' if ok else reason))
        return changes


def yaml_double(value: float) -> str:
    """Return a float as YAML text that ROS reads as a double (always with a '.')."""
    text = repr(float(value))
    if '.' not in text and 'inf' not in text and 'nan' not in text:
        mantissa, _, exponent = text.partition('e')
        text = mantissa + '.0' + (f'e{exponent}' if exponent else '')
    return text


def parameters_yaml(calibration: Calibration, header: str = '') -> str:
    """Return the ``/**: ros__parameters:`` YAML of a calibration, doubles with a point."""
    lines = [f'# {line}' for line in header.splitlines()]
    lines += ['/**:', '  ros__parameters:']
    lines += [f'    {name}: {yaml_double(value)}'
              for name, value in calibration.parameters().items()]
    return '\n'.join(lines) + '\n'


def report(calibration: Calibration, gyro_scale: float, accel_scale: float) -> str:
    """Return the measured values in parameter units and raw counts, one line each."""
    c = calibration
    rate = (c.samples - 1) / c.duration if c.duration > 0.0 else math.nan
    lines = [f'{c.samples} samples over {c.duration:.2f} s ({rate:.1f} Hz), '
             f'tilt {math.degrees(c.tilt):+.2f} deg',
             f'{"":17}{"mean":>16}{"":19}{"noise (1 sigma)":>18}']
    for k, axis in enumerate('xyz'):
        lines.append(
            f'gyro {axis} bias{"":6}{c.gyro_bias[k]:+14.6f} rad/s'
            f'{c.gyro_bias[k] * gyro_scale:+10.1f} counts{c.gyro_noise[k]:12.6f} rad/s'
            f'{c.gyro_noise[k] * gyro_scale:8.2f} counts')
    for k, axis in enumerate('xyz'):
        lines.append(
            f'accel {axis} offset{"":3}{c.accel_offset[k]:+14.6f} m/s2 '
            f'{c.accel_offset[k] * accel_scale:+10.1f} counts{c.accel_noise[k]:12.6f} m/s2 '
            f'{c.accel_noise[k] * accel_scale:8.2f} counts')
    return '\n'.join(lines)


def describe_changes(changes: list[Change], gyro_scale: float, accel_scale: float) -> str:
    """Return one line per parameter changed on a node, in parameter units and counts."""
    if not changes:
        return 'no running node has gyro_bias, accel_bias_y and accel_bias_z; nothing set live'
    lines = []
    for change in changes:
        unit, scale = ('rad/s', gyro_scale) if change.name == 'gyro_bias' else ('m/s2',
                                                                                accel_scale)
        status = 'set' if change.successful else f'REFUSED: {change.reason}'
        lines.append(f'{change.node}: {change.name} {change.old:.6f} -> {change.new:.6f} {unit}'
                     f' ({change.old * scale:+.1f} -> {change.new * scale:+.1f} counts) {status}')
    return '\n'.join(lines)


def parse_arguments(args: list[str]) -> argparse.Namespace:
    """Return the command line options (ROS arguments removed)."""
    parser = argparse.ArgumentParser(
        prog='calibrate', description='Measure the gyro bias and accelerometer offsets of a '
        'still, flat MinSeg from imu/data_raw, set them on the running estimators and write a '
        'params file.')
    parser.add_argument('--duration', type=float, default=10.0,
                        help='seconds to listen (default 10)')
    parser.add_argument('--output', '-o', default=DEFAULT_OUTPUT,
                        help=f'YAML file to write (default {DEFAULT_OUTPUT}); "" = none')
    parser.add_argument('--wait', type=float, default=FIRST_SAMPLE_WAIT,
                        help='seconds to wait for the first sample (default '
                        f'{FIRST_SAMPLE_WAIT:g})')
    parser.add_argument('--no-apply', action='store_true',
                        help='do not set the parameters on the running nodes')
    parser.add_argument('--gyro-full-scale', type=int, default=250, choices=GYRO_FULL_SCALES_DPS,
                        help='gyro full scale of the MPU-6050 in deg/s, for counts (default 250)')
    parser.add_argument('--accel-full-scale', type=int, default=4, choices=ACCEL_FULL_SCALES_G,
                        help='accelerometer full scale in g, for counts (default 4)')
    parser.add_argument('--min-samples', type=int, default=100,
                        help='fewest samples accepted (default 100)')
    options = parser.parse_args(args)
    if not 0.0 < options.duration < math.inf:
        parser.error(f'--duration must be a positive number of seconds, got {options.duration}')
    if not 0.0 <= options.wait < math.inf:
        parser.error(f'--wait must be 0 or more seconds, got {options.wait}')
    if options.output:
        folder = os.path.dirname(os.path.abspath(options.output))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            parser.error(f'--output {options.output}: cannot write in {folder}')
    return options


def run(node: CalibrateNode, options: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """Listen, measure, apply and write as ``options`` say; return the exit code."""
    gyro_scale = gyro_counts_per_rad_s(options.gyro_full_scale)
    accel_scale = accel_counts_per_m_s2(options.accel_full_scale)
    print(f'calibrate: listening to {node.resolve_topic_name("imu/data_raw")} for '
          f'{options.duration:g} s; keep the robot flat (battery holder down) and still',
          file=out, flush=True)
    t, gyro, accel = node.listen(options.duration, options.wait)
    try:
        calibration = calibrate(t, gyro, accel, gyro_counts_per_unit=gyro_scale,
                                accel_counts_per_unit=accel_scale,
                                limits=CalibrationLimits(min_samples=options.min_samples))
    except CalibrationError as error:
        print(f'calibrate: refused: {error}', file=out)
        return 1
    print(report(calibration, gyro_scale, accel_scale), file=out)
    if not options.no_apply:
        changes = node.apply(calibration.parameters())
        print(describe_changes(changes, gyro_scale, accel_scale), file=out)
    if options.output:
        stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
        header = (f'minseg_tilt calibration {stamp}: {calibration.samples} samples over '
                  f'{calibration.duration:.2f} s\nLoad with: --ros-args --params-file '
                  f'{options.output}')
        try:
            with open(options.output, 'w') as stream:
                stream.write(parameters_yaml(calibration, header))
        except OSError as error:
            print(f'calibrate: cannot write {options.output}: {error.strerror}', file=out)
            return 1
        print(f'wrote {options.output}', file=out)
    return 0


def main(args: list[str] | None = None) -> None:
    """Run the command line tool."""
    argv = ['calibrate', *(sys.argv[1:] if args is None else args)]
    options = parse_arguments(command_arguments(argv, 'calibrate')[1:])
    init_ros(argv, 'calibrate')
    node = CalibrateNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
    spinner.start()
    code = 130
    try:
        code = run(node, options)
    except KeyboardInterrupt:
        print('calibrate: interrupted, nothing changed', file=sys.stderr)
    finally:
        rclpy.try_shutdown()
        spinner.join(timeout=2.0)
        executor.shutdown()
        node.destroy_node()
    sys.exit(code)


def _spin(executor: SingleThreadedExecutor) -> None:
    while rclpy.ok():
        try:
            executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - the context went down under the thread
            if rclpy.ok():
                raise


if __name__ == '__main__':
    main()
