"""Node ``complementary_estimator``: lab eq. 3.2 on ``tilt/complementary`` (rad)."""

import math

from minseg_tilt.core.estimators import ComplementaryFilter, PARAMETER_RANGES
from minseg_tilt.estimator_node import ALPHA_SPEC, BIAS_AND_TIMING_SPECS, EstimatorNode
from minseg_tilt.parameters import Spec
from minseg_tilt.spin import main_for

# Opt-in options beyond the lab; with their defaults the node is eq. 3.2 exactly.
OPTION_SPECS = (
    Spec('time_constant', 0.0, 'Filter time constant tau; > 0 makes alpha = tau/(tau + dt) '
         'per sample, so a rate change does not retune the filter; 0 uses alpha', 's',
         PARAMETER_RANGES['time_constant']),
    Spec('accel_gating', False, 'Weight the accelerometer down while | |a| - g | says the '
         'robot accelerates (lab Task 8)'),
    Spec('gating_acceleration', 1.0, 'The | |a| - g | that halves the accelerometer weight',
         'm/s^2', PARAMETER_RANGES['gating_acceleration']),
    Spec('saturation', False, 'On a clipped gyro sample take the accelerometer angle instead '
         'of integrating the clipped rate (lab Task 7)'),
    Spec('gyro_full_scale', math.radians(250.0), 'Gyro clipping level for `saturation`; '
         "match the driver's gyro_full_scale_dps", 'rad/s',
         PARAMETER_RANGES['gyro_full_scale']),
)


class ComplementaryEstimatorNode(EstimatorNode):
    """Fuse the gyro rate and the accelerometer tilt with the complementary filter."""

    def __init__(self, **kwargs) -> None:
        super().__init__('complementary_estimator', ComplementaryFilter, 'tilt/complementary',
                         (*BIAS_AND_TIMING_SPECS, ALPHA_SPEC, *OPTION_SPECS), **kwargs)


main = main_for(ComplementaryEstimatorNode)


if __name__ == '__main__':
    main()
