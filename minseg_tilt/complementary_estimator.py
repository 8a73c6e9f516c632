"""Node ``complementary_estimator``: lab eq. 3.2 on ``tilt/complementary`` (rad)."""

from minseg_tilt.core.estimators import ComplementaryFilter
from minseg_tilt.estimator_node import ALPHA_SPEC, BIAS_AND_TIMING_SPECS, EstimatorNode
from minseg_tilt.spin import main_for


class ComplementaryEstimatorNode(EstimatorNode):
    """Fuse the gyro rate and the accelerometer tilt with the complementary filter."""

    def __init__(self, **kwargs) -> None:
        super().__init__('complementary_estimator', ComplementaryFilter, 'tilt/complementary',
                         (*BIAS_AND_TIMING_SPECS, ALPHA_SPEC), **kwargs)


main = main_for(ComplementaryEstimatorNode)


if __name__ == '__main__':
    main()
