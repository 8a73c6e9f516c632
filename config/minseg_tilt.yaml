# minseg_tilt with the lab's values (angle-estimation-lab.txt).
# Load with: ros2 run minseg_tilt <node> --ros-args --params-file <this file>
# Doubles are written with a decimal point: a parameter's type follows its default.

/**:
  ros__parameters:
    # 70 counts at ±250 deg/s (lab Preparation 8) = 70 / 131.072 deg/s, in rad/s.
    gyro_bias: 0.009321063815277334
    # Accelerometer offsets (lab Task 11), m/s²; `calibrate` measures them.
    accel_bias_y: 0.0
    accel_bias_z: 0.0
    # 0.0: dt from the message stamps. The lab's fixed Ts is 0.04 s.
    sample_time: 0.0
    max_gap: 0.5

complementary_estimator:
  ros__parameters:
    # Lab Task 10: alpha = 0.9 (time constant 0.36 s at the lab's 25 Hz).
    alpha: 0.9

kalman_estimator:
  ros__parameters:
    # Datasheet values, published defaults and physics; docs/accuracy.md says how each was
    # chosen (bench/crossval.py scores the ones chosen from data).
    gyro_noise_density: 8.726646259971648e-05   # rad/s/sqrt(Hz) = 0.005 deg/s/sqrt(Hz)
    gyro_bias_walk: 2.0e-05                     # rad/s/sqrt(s); bench/crossval.py rule
    accel_noise_density: 0.00392266             # m/s^2/sqrt(Hz) = 400 ug/sqrt(Hz)
    accel_lowpass_time: 1.2                     # s; pre-filter, 0 = off; crossval rule
    bias_follow_time: 20.0                      # s; before any rest; crossval rule
    rest_gyro_threshold: 0.03490658503988659    # rad/s = 2 deg/s; 0 = no rest detection
    rest_accel_threshold: 0.5                   # m/s^2
    rest_time: 1.5                              # s
    rest_filter_time: 0.5                       # s
    accel_disturbance_time: 0.0                 # s; > 0 weights the accelerometer down
    disturbance_window: 1.0                     # s
    gyro_scale_error: 0.03                      # MPU-6050 sensitivity tolerance 3 %
    scale_correlation_time: 30.0                # s; gyro scale learned, 0 = off; crossval rule
    drift_noise_factor: 10.0                    # on N_g where the gyro drifts; 1 = off; crossval rule
    accel_gain_error: 0.03                      # MPU-6050 accelerometer gain tolerance 3 %; 0 = off
    gyro_bias_sigma: 0.3490658503988659         # rad/s = 20 deg/s, MPU-6050 ZRO tolerance
    gyro_full_scale: 4.363323129985824          # rad/s = 250 deg/s (driver gyro_full_scale_dps)
    gravity: 9.80665                            # m/s^2

# port, baud, protocol and nominal_rate are left to the command line (-p port:=...): a
# node-specific entry here would take precedence over it.
driver:
  ros__parameters:
    gyro_full_scale_dps: 250
    accel_full_scale_g: 4
    frame_id: imu_link
    axis_remap: x y z
