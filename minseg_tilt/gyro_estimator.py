"""Node ``gyro_estimator``: the gyro integral of lab eq. 2.2 on ``tilt/gyro`` (rad)."""

from minseg_tilt.core.estimators import GyroIntegrator
from minseg_tilt.estimator_node import EstimatorNode
from minseg_tilt.spin import main_for


class GyroEstimatorNode(EstimatorNode):
    """Integrate the bias-compensated x rate of ``imu/data_raw``; publish ``tilt/gyro``."""

    def __init__(self, **kwargs) -> None:
        super().__init__('gyro_estimator', GyroIntegrator, 'tilt/gyro', **kwargs)


main = main_for(GyroEstimatorNode)


if __name__ == '__main__':
    main()
