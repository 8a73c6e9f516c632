"""
The scope in a real browser: headless Debian Chromium driven by selenium, simulated MinSeg.

The sim and the pipeline run in the namespace /lab and the scope with ``--namespace /lab``;
values on the nodes are read back through their parameter services. Without Chromium (not
root, apt-get failing) every test here is skipped with the reason.
"""

import pathlib
import re
import time

import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
from scope_session import browser, ensure_chromium, SimulatedSession
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

COMPLEMENTARY = '/lab/complementary_estimator'
CARD = f'[data-estimator="{COMPLEMENTARY}"]'


@pytest.fixture(scope='session')
def chromium():
    """Install Chromium when missing (as root); skip with the reason when that fails."""
    reason = ensure_chromium()
    if reason is not None:
        pytest.skip(f'no headless browser: {reason}')


@pytest.fixture(scope='module')
def session(chromium, tmp_path_factory):
    """Yield the running simulated session with the scope serving it."""
    running = SimulatedSession(tmp_path_factory.mktemp('scope'))
    try:
        running.wait_served()
        yield running
    finally:
        codes = running.close()
    assert codes['scope'] == 0, running.log('scope')
    assert 'Traceback' not in running.log('scope'), running.log('scope')


@pytest.fixture(scope='module')
def page(session):
    """Yield a browser showing the scope, once the estimators' controls are on the page."""
    from selenium.webdriver.common.by import By
    driver = browser()
    try:
        driver.get(session.url)
        assert wait_for(lambda: driver.find_elements(By.CSS_SELECTOR,
                                                     f'{CARD} .q-slider[data-parameter=alpha]'),
                        timeout=60.0), session.log('scope')
        yield driver
    finally:
        driver.quit()


def alpha_entry(page):
    """Return the number entry of the complementary estimator's alpha."""
    from selenium.webdriver.common.by import By
    return page.find_element(By.CSS_SELECTOR, f'{CARD} input[data-parameter=alpha]')


def type_into(element, text: str) -> None:
    """Replace an entry's text and press Enter."""
    from selenium.webdriver.common.keys import Keys
    element.send_keys(Keys.CONTROL, 'a')
    element.send_keys(Keys.DELETE)
    element.send_keys(text, Keys.ENTER)


def text(page, css: str) -> str:
    """Return the text of the first element matching ``css`` now ('' when there is none)."""
    return page.execute_script(
        'const element = document.querySelector(arguments[0]);'
        'return element ? element.innerText : "";', css)


def series_lengths(page, chart_class: str) -> dict[str, int]:
    """Return the number of points of each series the ECharts plot in the browser holds."""
    return page.execute_script(
        'const chart = getElement(document.querySelector(arguments[0])).chart;'
        'const out = {};'
        'for (const s of chart.getOption().series) { out[s.name] = s.data.length; }'
        'return out;', f'.{chart_class}')


def test_the_plots_receive_points_of_every_estimate_the_truth_and_the_imu(page):
    wanted = {'/lab/tilt/gyro', '/lab/tilt/accel', '/lab/tilt/complementary', '/lab/tilt/truth'}
    assert wait_for(lambda: all(series_lengths(page, 'scope-angles').get(name, 0) > 20
                                for name in wanted), timeout=30.0), \
        series_lengths(page, 'scope-angles')
    assert all(n > 20 for n in series_lengths(page, 'scope-rates').values())
    assert set(series_lengths(page, 'scope-accelerations')) == {
        f'/lab/imu/data_raw accel {axis}' for axis in 'xyz'}
    first = series_lengths(page, 'scope-angles')['/lab/tilt/complementary']
    assert first <= 2 * 600  # decimated for the screen: at most two points per bucket
    counts = page.find_element('css selector', '.scope-counts').text
    assert '/lab/tilt/complementary:' in counts and ' samples' in counts


def test_everything_the_page_loads_comes_from_the_scope_itself(page, session):
    resources = page.execute_script(
        'return performance.getEntriesByType("resource").map(entry => entry.name);')
    assert any('echart' in url for url in resources), resources
    outside = [url for url in resources if not url.startswith(session.url)
               and not url.startswith(session.url.replace('http', 'ws'))]
    assert outside == []


def test_dragging_alpha_sets_the_node_and_the_estimate_follows(page, ros):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    estimates = {'accel': [], 'complementary': []}
    for name, kept in estimates.items():
        ros.probe.create_subscription(Float64, f'/lab/tilt/{name}',
                                      lambda msg, kept=kept: kept.append(msg.data), 100)
    assert ros.get_parameters(COMPLEMENTARY, ['alpha'])[0] > 0.5
    slider = page.find_element(By.CSS_SELECTOR, f'{CARD} .q-slider[data-parameter=alpha]')
    thumb = slider.find_element(By.CSS_SELECTOR, '.q-slider__thumb')
    page.execute_script('arguments[0].scrollIntoView({block: "center"})', slider)
    to_left_end = slider.location['x'] - thumb.location['x'] - thumb.size['width']
    # a drag at a hand's pace: the slider sees each step before the next and the release
    ActionChains(page).click_and_hold(thumb).pause(0.1).move_by_offset(
        to_left_end // 2, 0).pause(0.1).move_by_offset(
        to_left_end - to_left_end // 2, 0).pause(0.1).release().perform()
    assert wait_for(lambda: ros.get_parameters(COMPLEMENTARY, ['alpha']) == [0.0], 10.0)
    assert wait_for(lambda: alpha_entry(page).get_attribute('value') == '0', 10.0)
    time.sleep(1.0)  # the sets of the drag all answered: the node keeps the last one
    assert ros.get_parameters(COMPLEMENTARY, ['alpha']) == [0.0]
    # alpha = 0 is the accelerometer angle alone (eq. 3.2): the estimate is now theta_a
    for kept in estimates.values():
        kept.clear()
    assert wait_for(lambda: len(estimates['complementary']) > 50, 10.0)
    accel = {round(v, 9) for v in estimates['accel']}
    assert sum(round(v, 9) in accel for v in estimates['complementary'][5:45]) >= 38
    tau = text(page, f'{CARD} .scope-tau')
    ts = float(re.search(r'Ts = ([0-9.e-]+) s', tau).group(1))
    assert tau.startswith('alpha = 0, ') and ts == pytest.approx(0.02, rel=0.02), tau
    assert 'tau = alpha*Ts/(1-alpha) = 0 s' in tau
    type_into(alpha_entry(page), '0.98')
    assert wait_for(lambda: ros.get_parameters(COMPLEMENTARY, ['alpha']) == [0.98], 10.0)
    assert wait_for(lambda: text(page, f'{CARD} .scope-tau').startswith('alpha = 0.98, '), 10.0)
    tau = text(page, f'{CARD} .scope-tau')
    ts = float(re.search(r'Ts = ([0-9.e-]+) s', tau).group(1))
    shown = float(re.search(r'tau = alpha\*Ts/\(1-alpha\) = ([0-9.e-]+) s', tau).group(1))
    assert shown == pytest.approx(0.98 * ts / 0.02, rel=1e-3), tau


def test_an_out_of_range_entry_shows_the_nodes_reason_and_keeps_the_old_value(page, ros):
    before = ros.get_parameters(COMPLEMENTARY, ['alpha'])
    type_into(alpha_entry(page), '1.5')
    reason = f'{CARD} .scope-reason[data-parameter=alpha]'
    assert wait_for(lambda: 'refused' in text(page, reason), 10.0)
    assert 'Parameter alpha out of range' in text(page, reason), text(page, reason)
    assert ros.get_parameters(COMPLEMENTARY, ['alpha']) == before
    assert wait_for(lambda: float(alpha_entry(page).get_attribute('value')) == before[0], 10.0)


def test_a_change_made_elsewhere_shows_up_on_the_page(page, ros):
    results = ros.set_parameters(COMPLEMENTARY, [Parameter('alpha', value=0.75)])
    assert results[0].successful
    assert wait_for(lambda: alpha_entry(page).get_attribute('value') == '0.75', 10.0)
    ros.set_parameters(COMPLEMENTARY, [Parameter('alpha', value=0.9)])
    assert wait_for(lambda: alpha_entry(page).get_attribute('value') == '0.9', 10.0)


def test_reset_answers_on_the_page(page):
    from selenium.webdriver.common.by import By
    page.find_element(By.CSS_SELECTOR, f'{CARD} .scope-reset').click()
    status = f'{CARD} .scope-reset-status'
    assert wait_for(lambda: text(page, status) == 'reset: estimate restarted', 10.0), \
        text(page, status)


def test_calibrate_shows_progress_then_the_values_and_applies_them_on_a_click(page, ros):
    from selenium.webdriver.common.by import By
    card = page.find_element(By.CSS_SELECTOR, '.scope-calibrate')
    type_into(card.find_element(By.CSS_SELECTOR, 'input'), '4')
    card.find_element(By.CSS_SELECTOR, '.scope-measure').click()
    result = '.scope-calibrate .scope-calibration'
    assert wait_for(lambda: text(page, result).startswith('listening'), 10.0), \
        text(page, result)
    assert wait_for(lambda: 'gyro x bias' in text(page, result), 60.0), text(page, result)
    assert ros.get_parameters(COMPLEMENTARY, ['gyro_bias']) == [0.0]  # not before the click
    page.find_element(By.CSS_SELECTOR, '.scope-calibrate .scope-apply').click()
    assert wait_for(lambda: f'{COMPLEMENTARY}: gyro_bias 0.000000 -> ' in text(page, result),
                    30.0), text(page, result)
    bias = ros.get_parameters(COMPLEMENTARY, ['gyro_bias'])[0]
    assert abs(bias * 7509.87 - 70.0) < 3.0  # the sim's 70 counts at 250 deg/s


def test_unplugging_the_board_turns_the_drivers_status_red_with_its_message(page, ros):
    def driver_row() -> str:  # the rows are redrawn when one changes: read them at once
        rows = page.execute_script('return [...document.querySelectorAll(".scope-diagnostic")]'
                                   '.map(row => row.innerText.replace(/\\s+/g, " "));')
        return next((row for row in rows if 'driver' in row), '')
    assert wait_for(lambda: driver_row().startswith('OK'), 20.0), driver_row()
    ros.call(SetBool, '/lab/sim/unplug', SetBool.Request(data=True))
    try:
        assert wait_for(lambda: driver_row().startswith(('ERROR', 'WARN')), 20.0), driver_row()
        assert 'not connected' in driver_row() or 'no bytes' in driver_row(), driver_row()
    finally:
        ros.call(SetBool, '/lab/sim/unplug', SetBool.Request(data=False))
    assert wait_for(lambda: driver_row().startswith('OK'), 20.0), driver_row()


def test_a_bag_folder_in_a_missing_folder_is_refused_with_a_notice(page, session):
    from selenium.webdriver.common.by import By
    card = page.find_element(By.CSS_SELECTOR, '.scope-record')
    type_into(card.find_element(By.CSS_SELECTOR, 'input'), 'no/such/bag')
    card.find_element(By.CSS_SELECTOR, '.scope-record-button').click()
    assert wait_for(lambda: 'no/such is not a folder' in text(page, '.q-notifications'), 10.0)
    assert 'Traceback' not in session.log('scope')
    assert not (pathlib.Path(session.work) / 'no').exists()


def test_record_starts_and_stops_a_bag_shown_with_its_path(page, session):
    from selenium.webdriver.common.by import By
    card = page.find_element(By.CSS_SELECTOR, '.scope-record')
    path_entry = card.find_element(By.CSS_SELECTOR, 'input')
    type_into(path_entry, 'page_bag')
    button = card.find_element(By.CSS_SELECTOR, '.scope-record-button')
    button.click()
    status = '.scope-record .scope-record-status'
    bag = pathlib.Path(session.work) / 'page_bag'
    assert wait_for(lambda: str(bag) in text(page, status) and 'MiB' in text(page, status),
                    30.0), text(page, status)
    # the recorder subscribes to a topic once it discovers its publisher: stop once the
    # progress line counts the raw IMU, however long discovery takes on a loaded machine
    assert wait_for(lambda: 'imu/data_raw' in text(page, status), 30.0), text(page, status)
    page.find_element(By.CSS_SELECTOR, '.scope-record .scope-record-button').click()
    assert wait_for(lambda: 'closed' in text(page, status), 30.0), text(page, status)
    assert (bag / 'metadata.yaml').is_file()
    assert 'imu/data_raw' in (bag / 'metadata.yaml').read_text()
