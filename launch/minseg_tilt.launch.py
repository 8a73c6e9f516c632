"""Start the MinSeg driver and the three tilt estimators with the installed config."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

EXECUTABLES = ('driver', 'gyro_estimator', 'accel_estimator', 'complementary_estimator')


def generate_launch_description():
    config = os.path.join(get_package_share_directory('minseg_tilt'), 'config',
                          'minseg_tilt.yaml')
    driver = {'port': LaunchConfiguration('port'),
              'nominal_rate': ParameterValue(LaunchConfiguration('nominal_rate'),
                                             value_type=float)}
    nodes = [
        Node(package='minseg_tilt', executable=name, name=name, output='screen',
             parameters=[config] + ([driver] if name == 'driver' else []))
        for name in EXECUTABLES
    ]
    return LaunchDescription([
        DeclareLaunchArgument('port', default_value='/dev/ttyACM0',
                              description='Serial device of the MinSeg'),
        DeclareLaunchArgument('nominal_rate', default_value='100.0',
                              description='Sample rate the board streams at, Hz (the sim: 25)'),
        *nodes,
    ])
