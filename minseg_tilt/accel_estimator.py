"""Node ``accel_estimator``: the accelerometer tilt atan2(a_y, a_z) on ``tilt/accel`` (rad)."""

from minseg_tilt.core.estimators import AccelTilt
from minseg_tilt.estimator_node import EstimatorNode
from minseg_tilt.spin import main_for


class AccelEstimatorNode(EstimatorNode):
    """Compute the tilt from the direction of gravity in ``imu/data_raw``."""

    def __init__(self, **kwargs) -> None:
        super().__init__('accel_estimator', AccelTilt, 'tilt/accel', **kwargs)


main = main_for(AccelEstimatorNode)


if __name__ == '__main__':
    main()
