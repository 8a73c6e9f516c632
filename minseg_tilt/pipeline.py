"""Executable ``pipeline``: the driver and the three estimators in one process, one executor."""

import sys

from minseg_tilt.accel_estimator import AccelEstimatorNode
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.driver import DriverNode
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.spin import spin_nodes

ESTIMATORS = (GyroEstimatorNode, AccelEstimatorNode, ComplementaryEstimatorNode)


def pipeline_nodes(**kwargs) -> list:
    """
    Return the driver and the estimators, the estimators fed by the driver in-process.

    The driver still publishes ``imu/data_raw`` for anyone else (``ros2 bag record``,
    ``calibrate``); the estimators take each sample straight from its reader thread
    instead of through DDS, which saves a delivery and a deserialisation per sample and
    estimator. ``kwargs`` go to every node (e.g. ``context``, ``parameter_overrides``).
    """
    estimators = [node_class(subscribe=False, **kwargs) for node_class in ESTIMATORS]
    driver = DriverNode(**kwargs)
    driver.listeners.extend(estimator.on_sample for estimator in estimators)
    return [driver, *estimators]


def main(args: list[str] | None = None) -> None:
    """
    Run the whole live path in one EventsExecutor: the deployment for a small computer.

    The nodes keep their names, topics and parameters (a ``--params-file`` with a section
    per node, or ``/**``, configures them all); only the process boundaries go.
    """
    sys.exit(spin_nodes(pipeline_nodes, args))


if __name__ == '__main__':
    main()
