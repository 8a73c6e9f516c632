"""Executable ``pipeline``: the driver and the three estimators in one process, one executor."""

import sys

from minseg_tilt.accel_estimator import AccelEstimatorNode
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.driver import DriverNode
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.spin import spin_nodes

NODES = (DriverNode, GyroEstimatorNode, AccelEstimatorNode, ComplementaryEstimatorNode)


def main(args: list[str] | None = None) -> None:
    """
    Run the whole live path in one EventsExecutor: the deployment for a small computer.

    The nodes keep their names, topics and parameters (a ``--params-file`` with a section
    per node, or ``/**``, configures them all); only the process boundaries go, and with
    them one serialisation hop and one executor wake-up per sample and node.
    """
    sys.exit(spin_nodes(NODES, args))


if __name__ == '__main__':
    main()
