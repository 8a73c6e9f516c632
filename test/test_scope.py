"""The scope without a browser: decimation, controls from descriptors, the node, the jobs."""

import math
import os
import signal
import struct
import subprocess
import sys
import time
import urllib.request

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from minseg_tilt import scope_jobs, scope_node
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode, OPTION_SPECS
from minseg_tilt.core.scope_traces import median_interval, Trace
from minseg_tilt.driver import DriverNode
from minseg_tilt.estimator_node import ALPHA_SPEC, BIAS_AND_TIMING_SPECS
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.scope import RosThread
from minseg_tilt.scope_address import is_loopback, port_problem
from minseg_tilt.scope_controls import control_for, SLIDER_STEPS
from minseg_tilt.scope_jobs import bag_path_problem, Calibrator, Recording
from minseg_tilt.scope_node import float64_value, is_tilt_topic, ScopeNode
from minseg_tilt.sim import SimNode, SPECS as SIM_SPECS
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_harness import wait_for
from scope_session import child_environment, free_port
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64

# -- decimation --


def test_a_one_sample_spike_in_a_1khz_stream_survives_decimation():
    trace = Trace()
    for k in range(60_000):  # 60 s at 1 kHz
        trace.add(k / 1000.0, 50.0 if k == 41_234 else math.sin(k / 1000.0))
    points = trace.render(now=60.0, window=60.0)
    assert len(points) <= 2 * 600
    assert max(v for _, v in points) == 50.0
    assert min(v for _, v in points) == pytest.approx(-1.0, abs=1e-3)


def test_memory_is_bounded_by_the_longest_window():
    trace = Trace(bucket=0.01, span=60.0)
    for k in range(200_000):  # 200 s at 1 kHz
        trace.add(k / 1000.0, 1.0)
    assert trace.buckets().shape[0] <= 6002
    assert trace.count == 200_000


@pytest.mark.parametrize('window', [5.0, 10.0, 60.0])
def test_render_gives_the_last_window_and_one_point_per_flat_bucket(window):
    trace = Trace()
    for k in range(100 * 70):  # 70 s at 100 Hz, constant
        trace.add(k / 100.0, 2.0)
    points = trace.render(now=70.0, window=window)
    times = [t for t, _ in points]
    assert min(times) >= 70.0 - window - 1e-9 and max(times) <= 70.0
    assert len(times) == len(set(times))  # flat: min == max, one point each
    assert {v for _, v in points} == {2.0}


def test_non_finite_samples_are_counted_not_drawn():
    trace = Trace()
    for k, value in enumerate([1.0, math.nan, math.inf, 3.0]):
        trace.add(k * 0.1, value)
    assert trace.count == 4 and trace.last == 3.0
    assert [v for _, v in trace.render(1.0, 5.0)] == [1.0, 3.0]
    assert Trace().render(1.0, 5.0) == []


@pytest.mark.parametrize('value', [0.0, -1.25, math.pi, -math.inf])
def test_a_serialized_float64_is_read_without_building_the_message(value):
    data = serialize_message(Float64(data=value))
    assert float64_value(data) == value
    big_endian = b'\x00\x00\x00\x00' + struct.pack('>d', value)
    assert float64_value(big_endian) == value


@pytest.mark.parametrize('topic, angle', [
    ('/tilt/gyro', True), ('/robot/tilt/complementary', True), ('/tilt/truth', True),
    ('/tilt/kalman/gyro_bias', False), ('/tilt', False), ('/robot/tilted/x', False),
    ('/imu/data_raw', False)])
def test_only_tilt_angles_go_on_the_angle_plot(topic, angle):
    assert is_tilt_topic(topic) is angle


def test_median_interval_is_the_sample_time_despite_jitter_and_repeats():
    stamps = np.arange(200) * 0.01 + np.tile([0.0, 0.002, -0.001, 0.0], 50)
    repeated = np.r_[stamps[:10], stamps[9], stamps[10:]]
    assert median_interval(repeated) == pytest.approx(0.01, rel=0.2)
    assert math.isnan(median_interval(np.array([1.0])))


# -- controls from the package's own descriptors --


def spec_control(spec):
    descriptor = spec.descriptor()
    descriptor.name = spec.name
    value_type = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
                  bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}
    return control_for(descriptor, value_type[type(spec.default)])


@pytest.mark.parametrize('spec', [*BIAS_AND_TIMING_SPECS, ALPHA_SPEC, *OPTION_SPECS, *SIM_SPECS],
                         ids=lambda spec: spec.name)
def test_every_parameter_gets_the_control_its_spec_describes(spec):
    control = spec_control(spec)
    assert control.read_only == spec.read_only
    assert control.description.startswith(spec.description)
    if spec.limits is None:
        assert not control.has_range
    else:
        assert (control.low, control.high) == spec.limits
        span = spec.limits[1] - spec.limits[0]
        assert 0 < control.step <= span / (SLIDER_STEPS / 2 if isinstance(spec.default, float)
                                           else 1)
    assert control.kind == {float: 'double', int: 'integer', bool: 'bool',
                            str: 'string'}[type(spec.default)]
    if spec.choices:
        assert all(str(choice) in control.constraints for choice in spec.choices)


def test_alpha_slider_moves_in_thousandths_and_an_integer_entry_stays_a_double():
    control = spec_control(ALPHA_SPEC)
    assert control.step == 0.001
    assert control.coerce(1) == 1.0 and type(control.coerce(1)) is float
    seed = spec_control(next(s for s in SIM_SPECS if s.name == 'seed'))
    assert seed.coerce(3.0) == 3 and type(seed.coerce(3.0)) is int
    with pytest.raises(ValueError, match='integer'):
        seed.coerce(2.5)


# -- the node on a live graph --


def wait_result(future, timeout=10.0):
    assert wait_for(future.done, timeout), 'no answer'
    return future.result()


@pytest.fixture
def robot(ros):
    """Two estimators in /robot, one in /other, and the scope looking at /robot only."""
    complementary = ros.start(ComplementaryEstimatorNode, namespace='/robot')
    ros.start(GyroEstimatorNode, namespace='/robot')
    ros.start(ComplementaryEstimatorNode, namespace='/other')
    scope = ros.start(ScopeNode, namespace_filter='/robot')
    assert wait_for(lambda: len(scope.estimator_list()) == 2, 20.0), scope.estimators
    return scope, complementary


def test_the_scope_finds_the_estimators_of_its_namespace_with_their_descriptors(robot):
    scope, _ = robot
    names = [e.name for e in scope.estimator_list()]
    assert names == ['/robot/complementary_estimator', '/robot/gyro_estimator']
    complementary = scope.estimator_list()[0]
    assert 'alpha' in complementary.controls and 'alpha' not in scope.estimator_list()[1].controls
    alpha = complementary.controls['alpha']
    assert (alpha.low, alpha.high, alpha.kind) == (0.0, 1.0, 'double')
    assert scope.value(complementary, 'alpha') == 0.98
    assert 'use_sim_time' not in complementary.controls


def test_a_set_is_applied_a_refusal_keeps_the_old_value_with_the_nodes_reason(robot):
    scope, node = robot
    estimator = scope.estimator_list()[0]
    result = wait_result(scope.set_parameter(estimator, 'alpha', 0.5))
    assert result.successful and result.value == 0.5
    assert node.get_parameter('alpha').value == 0.5
    refused = wait_result(scope.set_parameter(estimator, 'alpha', 1.5))
    assert not refused.successful and 'Parameter alpha out of range' in refused.reason
    assert refused.value == 0.5 and node.get_parameter('alpha').value == 0.5
    typed = wait_result(scope.set_parameter(estimator, 'max_gap', 2))  # an int typed: a double
    assert typed.successful and node.get_parameter('max_gap').value == 2.0


def test_a_change_made_elsewhere_arrives_through_parameter_events(robot, ros):
    scope, _ = robot
    estimator = scope.estimator_list()[0]
    version = estimator.version
    results = ros.set_parameters('/robot/complementary_estimator',
                                 [Parameter('alpha', value=0.7)])
    assert results[0].successful
    assert wait_for(lambda: scope.value(estimator, 'alpha') == 0.7)
    assert estimator.version > version


def test_an_estimator_that_leaves_the_graph_is_marked_absent(robot, ros):
    scope, _ = robot
    gyro = next(node for node in ros._nodes if node.get_fully_qualified_name()
                == '/robot/gyro_estimator')
    ros.destroy(gyro)
    estimators = {e.name: e for e in scope.estimator_list()}
    assert wait_for(lambda: not estimators['/robot/gyro_estimator'].present, 10.0)
    assert estimators['/robot/complementary_estimator'].present


def test_reset_calls_the_estimators_service(robot):
    scope, _ = robot
    assert wait_result(scope.reset(scope.estimator_list()[0])) == (True, 'estimate restarted')


def test_a_call_the_page_stopped_waiting_for_does_not_stop_the_executor(robot):
    scope, _ = robot
    estimator = scope.estimator_list()[0]
    given_up = [scope.reset(estimator), scope.set_parameter(estimator, 'alpha', 0.5)]
    assert all(future.cancel() for future in given_up)  # as asyncio.wait_for does on timeout
    assert wait_result(scope.reset(estimator)) == (True, 'estimate restarted')
    assert wait_result(scope.set_parameter(estimator, 'alpha', 0.6)).value == 0.6


def test_the_ros_thread_keeps_spinning_after_a_callback_fails(ros):
    thread = RosThread(SingleThreadedExecutor(context=ros.context))
    node = Node('failing', context=ros.context)
    ticks = []

    def tick() -> None:
        ticks.append(time.monotonic())
        if len(ticks) == 1:
            raise RuntimeError('the first tick fails')
    node.create_timer(0.05, tick)
    thread.start()
    thread.add_node(node)
    try:
        assert wait_for(lambda: len(ticks) >= 3, 10.0), ticks
    finally:
        thread.remove_node(node)
        thread.stop()
        node.destroy_node()


def restart_as(ros, scope, node_class, name):
    """Destroy the node called ``name`` and start a ``node_class`` under that name."""
    old = next(node for node in ros._nodes if node.get_fully_qualified_name() == name)
    ros.destroy(old)
    assert wait_for(lambda: not scope.estimators[name].present, 10.0)
    namespace, _, leaf = name.rpartition('/')
    return ros.start(node_class, namespace=namespace,
                     cli_args=['--ros-args', '-r', f'__node:={leaf}'])


def test_an_estimator_restarted_under_its_name_is_read_again(ros):
    ros.start(GyroEstimatorNode, namespace='/robot',
              cli_args=['--ros-args', '-r', '__node:=estimator'])
    scope = ros.start(ScopeNode, namespace_filter='/robot')
    assert wait_for(lambda: len(scope.estimator_list()) == 1, 20.0)
    estimator = scope.estimator_list()[0]
    assert estimator.name == '/robot/estimator' and 'alpha' not in estimator.controls
    loads = estimator.loads
    restart_as(ros, scope, ComplementaryEstimatorNode, '/robot/estimator')
    assert wait_for(lambda: estimator.loads > loads and estimator.loaded, 20.0)
    assert 'alpha' in estimator.controls and scope.value(estimator, 'alpha') == 0.98


def test_a_load_without_an_answer_is_tried_again(ros, monkeypatch):
    monkeypatch.setattr(scope_node, 'SERVICE_TIMEOUT', 1.0)
    unspun = GyroEstimatorNode(context=ros.context, namespace='/robot')  # never answers
    ros._nodes.append(unspun)
    scope = ros.start(ScopeNode, namespace_filter='/robot')
    name = '/robot/gyro_estimator'
    assert wait_for(lambda: name in scope.estimators and scope.estimators[name].loading, 20.0)
    restart_as(ros, scope, GyroEstimatorNode, name)
    assert wait_for(lambda: scope.estimators[name].loaded, 20.0)
    assert 'gyro_bias' in scope.estimators[name].controls


def test_tilt_and_imu_streams_are_kept_in_degrees_and_the_sample_time_measured(robot, ros):
    scope, _ = robot
    tilt = ros.publisher(Float64, '/robot/tilt/test')
    imu = ros.publisher(Imu, '/robot/imu/data_raw')
    outside = ros.publisher(Float64, '/other/tilt/complementary')
    assert wait_for(lambda: '/robot/imu/data_raw' in scope.imu_topics, 10.0)
    assert wait_for(lambda: '/robot/tilt/test' in scope.tilt_topics, 10.0)
    message = Imu()
    message.angular_velocity.x = math.radians(30.0)
    message.linear_acceleration.z = 9.81

    def publish_some() -> bool:
        for k in range(20):
            message.header.stamp.sec, message.header.stamp.nanosec = 100, 20_000_000 * k
            imu.publish(message)
            tilt.publish(Float64(data=-math.pi / 2))
            outside.publish(Float64(data=1.0))
            time.sleep(0.005)
        summary = scope.trace_summary()
        return summary.get('/robot/imu/data_raw gyro x', (0,))[0] >= 20
    assert wait_for(publish_some, 10.0)
    summary = scope.trace_summary()
    assert summary['/robot/tilt/test'][1] == pytest.approx(-90.0)
    assert summary['/robot/imu/data_raw gyro x'][1] == pytest.approx(30.0)
    assert summary['/robot/imu/data_raw accel z'][1] == pytest.approx(9.81)
    assert '/other/tilt/complementary' not in summary
    assert scope.measured_sample_time() == pytest.approx(0.02)
    rendered = scope.render(['/robot/tilt/test'], 10.0)['/robot/tilt/test']
    assert rendered and all(-10.0 <= t <= 0.0 for t, _ in rendered)


def test_diagnostics_keep_the_latest_level_and_message_per_name(robot, ros):
    scope, _ = robot
    publisher = ros.publisher(DiagnosticArray, '/diagnostics', 10)

    def published(level: int, message: str) -> bool:
        publisher.publish(DiagnosticArray(status=[DiagnosticStatus(
            level=bytes([level]), name='test: link', message=message)]))
        return any(d.name == 'test: link' and d.level == level and d.message == message
                   for d in scope.diagnostic_list())
    assert wait_for(lambda: published(0, 'fine'), 10.0)
    assert wait_for(lambda: published(2, 'cable pulled'), 10.0)


# -- the jobs --


def test_calibrate_measures_a_still_robot_then_applies_on_request(ros, tmp_path):
    link = str(tmp_path / 'minseg')
    complementary = ros.start(ComplementaryEstimatorNode)
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=link), Parameter('reconnect_period', value=0.1)])
    ros.start(SimNode, parameter_overrides=[
        Parameter('rate', value=100.0), Parameter('session', value='still'),
        Parameter('link', value=link)])
    assert wait_for(lambda: driver.connected)
    calibrator = Calibrator(ros.executor.add_node, ros.executor.remove_node,
                            context=ros.context)
    state = calibrator.measure(1.5)
    assert state.phase == 'measured', state.text
    assert state.progress == 1.0 and state.samples >= 100
    assert 'gyro x bias' in state.text and 'counts' in state.text
    assert complementary.get_parameter('gyro_bias').value == 0.0  # nothing set yet
    state = calibrator.apply()
    assert state.phase == 'applied'
    bias = complementary.get_parameter('gyro_bias').value
    assert abs(bias * 7509.87 - 70.0) < 3.0  # the sim's 70 counts at 250 deg/s
    assert '/complementary_estimator: gyro_bias 0.000000 -> ' in state.text


def test_calibrate_without_samples_is_refused_with_the_reason(ros):
    calibrator = Calibrator(ros.executor.add_node, ros.executor.remove_node,
                            context=ros.context)
    state = calibrator.measure(0.5, first_sample_wait=0.5)
    assert state.phase == 'refused' and state.text.startswith('refused: ')
    assert calibrator.apply().phase == 'refused'


def still_samples(duration, first_sample_wait):
    """Return 3 s of a still, flat robot at 100 Hz, as CalibrateNode.listen does."""
    noise = np.random.default_rng(1).normal(0.0, 1e-3, (300, 6))
    gyro = 0.01 + noise[:, :3]
    accel = np.array([0.0, 0.0, 9.81]) + noise[:, 3:]
    return np.arange(300) * 0.01, gyro, accel


def test_measuring_again_or_a_failed_listen_destroys_the_node_it_leaves(ros, monkeypatch):
    destroyed = []
    original = scope_jobs._CalibrateNode.destroy_node
    monkeypatch.setattr(scope_jobs._CalibrateNode, 'destroy_node',
                        lambda node: (destroyed.append(node), original(node)))
    added = []
    calibrator = Calibrator(lambda node: (added.append(node), ros.executor.add_node(node)),
                            ros.executor.remove_node, context=ros.context)
    monkeypatch.setattr(scope_jobs._CalibrateNode, 'listen', lambda node, *a: still_samples(*a))
    assert calibrator.measure(3.0).phase == 'measured', calibrator.state.text
    assert calibrator.measure(3.0).phase == 'measured'
    assert destroyed == added[:1]  # the first, never applied, once the second listens

    def cut(node, *_):
        raise KeyboardInterrupt
    monkeypatch.setattr(scope_jobs._CalibrateNode, 'listen', cut)
    with pytest.raises(KeyboardInterrupt):
        calibrator.measure(3.0)
    assert destroyed == added and len(added) == 3
    assert calibrator.state.phase == 'idle' and not calibrator.busy


def test_a_bag_folder_must_be_new_in_a_folder_that_exists(tmp_path):
    assert bag_path_problem(tmp_path / 'bag') is None
    assert bag_path_problem(tmp_path) == f'{tmp_path} exists already; choose another folder'
    assert bag_path_problem(tmp_path / 'no' / 'bag') == \
        f'{tmp_path / "no"} is not a folder; choose a bag folder in one'
    (tmp_path / 'file').touch()
    assert 'is not a folder' in bag_path_problem(tmp_path / 'file' / 'bag')


def test_a_recording_runs_record_and_stops_it_like_ctrl_c(tmp_path):
    recording = Recording(tmp_path / 'bag')
    assert wait_for(lambda: 'writing' in recording.status or 'MiB' in recording.status, 30.0), \
        recording.lines
    assert recording.running
    assert recording.stop() == 0
    assert not recording.running and 'closed' in recording.status, recording.lines
    assert str(tmp_path / 'bag') in recording.status
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()


# -- the executable --


def test_loopback_addresses():
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('192.168.1.10')


def test_a_port_in_use_is_a_one_line_error():
    port = free_port()
    import socket
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', port))
        taken.listen()
        assert 'Address already in use' in port_problem('127.0.0.1', port)
        run = subprocess.run([sys.executable, '-m', 'minseg_tilt.scope', '--port', str(port)],
                             capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        f'scope: cannot serve on 127.0.0.1:{port}: Address already in use '
        '(choose another with --port)']
    assert 'cannot resolve' in port_problem('no-such-host.invalid', 8080)


def served(url: str) -> bool:
    """Return whether ``url`` answers 200."""
    try:
        with urllib.request.urlopen(url, timeout=2.0) as answer:
            return answer.status == 200
    except OSError:
        return False


def test_another_address_warns_and_ctrl_c_ends_the_scope_cleanly(tmp_path):
    port = free_port()
    scope = subprocess.Popen([sys.executable, '-m', 'minseg_tilt.scope', '--host', '0.0.0.0',
                              '--port', str(port)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                             env=child_environment())
    try:
        first = scope.stdout.readline()
        assert first.startswith(f'scope: serving http://0.0.0.0:{port}/')
        assert wait_for(lambda: served(f'http://127.0.0.1:{port}/'), 60.0)  # on that port
    finally:
        os.kill(scope.pid, signal.SIGINT)
        out, err = scope.communicate(timeout=30)
    assert scope.returncode == 0, err
    assert 'anyone who can reach this address' in err and 'change its parameters' in err
    assert 'Traceback' not in err + out
    assert not (tmp_path / '.nicegui').exists()
