"""A live in-process session recorded to a bag: sim, driver, estimators and ``record``."""

import pathlib

from minseg_tilt.accel_estimator import AccelEstimatorNode
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.driver import DriverNode
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.record import BagWriter, RecordNode
from minseg_tilt.sim import SimNode, TRUTH_QOS
from rclpy.parameter import Parameter
from ros_harness import wait_for
from std_msgs.msg import Float64

RATE = 100.0          # Hz
SECONDS = 3.0         # s of simulated samples
GYRO_BIAS = 0.004     # rad/s set on the estimators: less than the sim's 70 counts
ALPHA = 0.9
TOPICS = ('/imu/data_raw', '/tilt/gyro', '/tilt/accel', '/tilt/complementary', '/tilt/truth')


def record_live_session(ros, path: pathlib.Path, storage: str = 'mcap',
                        topics: tuple[str, ...] = TOPICS) -> dict[str, int]:
    """
    Record a still session of SECONDS s at RATE Hz through the whole pipeline into ``path``.

    ``topics`` are the topics recorded (TOPICS: the samples, the three estimates, the truth).

    The sim plays once (no loop); the bag is closed once its counts stop changing with one
    estimate of each kind per sample. Return the messages written per topic.
    """
    link = str(path.parent / f'{path.name}.tty')
    bag = BagWriter(path, storage)
    estimator_parameters = [Parameter('gyro_bias', value=GYRO_BIAS)]
    ros.start(GyroEstimatorNode, parameter_overrides=estimator_parameters)
    ros.start(AccelEstimatorNode, parameter_overrides=estimator_parameters)
    ros.start(ComplementaryEstimatorNode,
              parameter_overrides=[*estimator_parameters, Parameter('alpha', value=ALPHA)])
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=link), Parameter('reconnect_period', value=0.01),
        Parameter('nominal_rate', value=RATE)])
    # a stand-in truth publisher, so the recorder subscribes before the sim streams
    ros.publisher(Float64, 'tilt/truth', TRUTH_QOS)
    recorder = ros.start(RecordNode, bag=bag, topics=topics)
    assert wait_for(lambda: not recorder.pending), f'no publisher for {recorder.pending}'
    sim = ros.start(SimNode, parameter_overrides=[
        Parameter('rate', value=RATE), Parameter('session', value='still'),
        Parameter('still_duration', value=SECONDS), Parameter('loop', value=False),
        Parameter('link', value=link)])
    assert wait_for(lambda: driver.connected)
    assert wait_for(sim.finished.is_set, SECONDS + 10.0), 'the session did not end'

    def settled() -> bool:
        before = dict(bag.counts)
        wait_for(lambda: False, 0.3)
        imu = before.get('/imu/data_raw', 0)
        return (before == bag.counts and imu > 0
                and all(before.get(t, 0) == imu for t in TOPICS[1:4]))
    assert wait_for(settled, 10.0), f'estimates missing: {bag.counts}'
    bag.close()
    return dict(bag.counts)
