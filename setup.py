from glob import glob

from setuptools import find_packages, setup

package_name = 'minseg_tilt'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'pyserial'],
    extras_require={'test': ['pytest', 'hypothesis']},
    zip_safe=True,
    maintainer='minseg_tilt developers',
    maintainer_email='minseg-tilt@example.com',
    description='Tilt-angle estimation for the MinSeg MPU-6050 on ROS 2',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver = minseg_tilt.driver:main',
            'gyro_estimator = minseg_tilt.gyro_estimator:main',
            'accel_estimator = minseg_tilt.accel_estimator:main',
            'complementary_estimator = minseg_tilt.complementary_estimator:main',
            'kalman_estimator = minseg_tilt.kalman_estimator:main',
            'demo = minseg_tilt.demo:main',
            'sim = minseg_tilt.sim:main',
            'calibrate = minseg_tilt.calibrate:main',
            'record = minseg_tilt.record:main',
            'analyze = minseg_tilt.analyze:main',
            'bode = minseg_tilt.bode:main',
            'pipeline = minseg_tilt.pipeline:main',
            'reindex = minseg_tilt.reindex:main',
            'scope = minseg_tilt.scope:main',
        ],
    },
)
