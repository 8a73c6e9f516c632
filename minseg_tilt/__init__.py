"""minseg_tilt: tilt-angle estimation for the MinSeg's MPU-6050 on ROS 2."""
