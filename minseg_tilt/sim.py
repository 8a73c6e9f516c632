"""
Node ``sim``: a simulated MinSeg streaming raw MPU-6050 counts on a pseudo-terminal.

It opens a pseudo-terminal (optionally behind the symlink ``link``), plays a scripted
session through the sensor model at ``rate`` Hz on a monotonic schedule, writes each sample
in the chosen wire format and publishes the true angle (rad) on ``tilt/truth`` right after.
``~/unplug`` (std_srvs/SetBool) pulls the cable (true) or plugs it back in (false).
"""

import threading
import time

from minseg_tilt.core.protocol import encode_frame, format_csv, format_i2cdevlib
from minseg_tilt.core.simulation import (
    lab_session, SensorModel, Session, SimulatedMinSeg, still_session)
from minseg_tilt.parameters import declare_all, Spec
from minseg_tilt.pty_board import PtyBoard
from minseg_tilt.spin import main_for
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

ENCODERS = {'binary': encode_frame, 'csv': format_csv, 'i2cdevlib': format_i2cdevlib}
SESSIONS = ('lab', 'still')
TRUTH_QOS = QoSProfile(depth=10)
RESYNC_AFTER = 1.0  # s behind schedule (e.g. the process was stopped) restarts the schedule

SPECS = (
    Spec('rate', 25.0, 'Sample rate (the lab samples with Ts = 0.04 s, i.e. 25 Hz)', 'Hz',
         (1.0, 1000.0), read_only=True),
    Spec('protocol', 'binary', 'Wire format written to the pseudo-terminal',
         choices=tuple(ENCODERS), read_only=True),
    Spec('link', '', 'Symlink made to point to the pseudo-terminal (replaced if present); '
         'empty = none', read_only=True),
    Spec('session', 'lab', 'Scripted session: lab (60 s, Tasks 2-8) or still (flat, for '
         'calibration)', choices=SESSIONS, read_only=True),
    Spec('still_duration', 10.0, 'Length of the still session', 's', (0.1, 86400.0),
         read_only=True),
    Spec('loop', True, 'Start the session over when it ends; false stops streaming',
         read_only=True),
    Spec('seed', 0, 'Seed of the sensor noise', '', (0, 2 ** 31 - 1), read_only=True),
    Spec('gyro_bias_counts', 70, 'Gyro x bias (lab Preparation 8)', 'counts',
         (-32768, 32767), read_only=True),
    Spec('accel_offset_x_counts', 0, 'Accelerometer x offset', 'counts', (-32768, 32767),
         read_only=True),
    Spec('accel_offset_y_counts', 120, 'Accelerometer y offset (lab Task 11)', 'counts',
         (-32768, 32767), read_only=True),
    Spec('accel_offset_z_counts', -200, 'Accelerometer z offset (lab Task 11)', 'counts',
         (-32768, 32767), read_only=True),
)


def make_session(values: dict) -> Session:
    """Return the session the parameter values name."""
    if values['session'] == 'still':
        return still_session(values['still_duration'])
    return lab_session()


def make_model(values: dict) -> SensorModel:
    """Return the sensor model with the bias and offsets from the parameter values."""
    return SensorModel(
        gyro_bias_counts=(values['gyro_bias_counts'], 0, 0),
        accel_offset_counts=tuple(values[f'accel_offset_{axis}_counts'] for axis in 'xyz'))


class SimNode(Node):
    """Stand in for the MinSeg: raw counts on a pseudo-terminal, the truth on ROS."""

    def __init__(self, **kwargs) -> None:
        super().__init__('sim', **kwargs)
        values = declare_all(self, SPECS)
        self.rate = values['rate']
        self._encode = ENCODERS[values['protocol']]
        self._loop = values['loop']
        self.source = SimulatedMinSeg(make_session(values), self.rate, make_model(values),
                                      values['seed'], loop=self._loop)
        self.board = PtyBoard(link=values['link'] or None)
        self.samples_written = 0
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._truth = self.create_publisher(Float64, 'tilt/truth', TRUTH_QOS)
        self.create_service(SetBool, '~/unplug', self._on_unplug)
        self.get_logger().info(
            f'simulated MinSeg on {self.board.path}'
            + (f' (link {self.board.link})' if self.board.link else '')
            + f': {values["session"]} session, {values["protocol"]} at {self.rate:g} Hz')
        self._writer = threading.Thread(target=self._stream, name='sim-writer', daemon=True)
        self._writer.start()

    @property
    def device_path(self) -> str:
        """Return the pseudo-terminal's device name (it changes on each replug)."""
        return self.board.path

    def _stream(self) -> None:
        period = 1.0 / self.rate
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            if self.source.finished:
                self.get_logger().info(
                    f'session ended after {self.samples_written} samples; streaming stopped')
                self.finished.set()
                return
            _, truth, sample = self.source.next_sample()
            delay = start + k * period - time.monotonic()
            if delay < -RESYNC_AFTER:
                start, delay = start - delay, 0.0
            if delay > 0.0 and self._stop.wait(delay):
                return
            self.board.write(self._encode(sample))
            self.samples_written += 1
            k += 1
            try:
                self._truth.publish(Float64(data=truth))
            except Exception:  # noqa: BLE001 - the context went down under the thread
                if self.context.ok():
                    raise
                return

    def _on_unplug(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        if request.data:
            self.board.unplug()
            response.message = 'unplugged'
        else:
            try:
                self.board.replug()
            except ValueError as error:   # the link's folder went away meanwhile
                response.message = f'cannot plug in: {error}'
                self.get_logger().error(response.message)
                return response
            response.message = f'plugged in on {self.board.path}'
        self.get_logger().info(f'cable {response.message}')
        response.success = True
        return response

    def destroy_node(self) -> None:
        """Stop streaming, close the pseudo-terminal (and its link), destroy the node."""
        self._stop.set()
        self._writer.join(timeout=5.0)
        self.board.close()
        super().destroy_node()


main = main_for(SimNode)


if __name__ == '__main__':
    main()
