"""A simulated MinSeg session with the scope serving it, for the scope's browser tests."""

import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

CHROMIUM = '/usr/bin/chromium'
CHROMEDRIVER = '/usr/bin/chromedriver'
CHROMIUM_FLAGS = ('--headless=new', '--no-sandbox', '--disable-gpu', '--disable-quic',
                  '--no-first-run', '--disable-background-networking',
                  '--disable-component-update', '--disable-sync', '--window-size=1400,2000')
APT_TIMEOUT = 900  # s for apt-get to install chromium the first time


def free_port() -> int:
    """Return a TCP port nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def child_environment() -> dict[str, str]:
    """
    Return this environment without pytest's PYTEST_CURRENT_TEST, for a scope to run in.

    NiceGUI takes that variable for its own test mode and then ignores host and port.
    """
    return {name: value for name, value in os.environ.items()
            if name != 'PYTEST_CURRENT_TEST'}


def ensure_chromium() -> str | None:
    """
    Return None when Debian's chromium and chromium-driver are there, else why not.

    Installs them with apt-get when they are missing and this runs as root (as CI does).
    """
    if os.access(CHROMIUM, os.X_OK) and os.access(CHROMEDRIVER, os.X_OK):
        return None
    if os.geteuid() != 0:
        return 'chromium and chromium-driver are not installed and this is not root'
    if shutil.which('apt-get') is None:
        return 'chromium is not installed and there is no apt-get'
    env = {**os.environ, 'DEBIAN_FRONTEND': 'noninteractive'}
    try:
        for command in (['apt-get', 'update'],
                        ['apt-get', 'install', '-y', 'chromium', 'chromium-driver']):
            run = subprocess.run(command, capture_output=True, text=True, env=env,
                                 timeout=APT_TIMEOUT)
            if run.returncode != 0:
                last = (run.stderr.strip().splitlines() or ['no output'])[-1]
                return f'{" ".join(command)} failed: {last}'
    except subprocess.TimeoutExpired:
        return f'apt-get took more than {APT_TIMEOUT} s'
    if not (os.access(CHROMIUM, os.X_OK) and os.access(CHROMEDRIVER, os.X_OK)):
        return 'apt-get installed chromium but not /usr/bin/chromium and /usr/bin/chromedriver'
    return None


def browser():
    """Return a selenium driver of a headless Chromium with a fresh profile."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument('--user-data-dir=' + tempfile.mkdtemp(prefix='scope_chromium_'))
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


class SimulatedSession:
    """The sim and the pipeline in ``namespace``, and the scope on a free port."""

    def __init__(self, work: pathlib.Path, namespace: str = '/lab', rate: float = 50.0,
                 scope_args: tuple = ()) -> None:
        self.work, self.namespace = work, namespace
        self.port = free_port()
        self.url = f'http://127.0.0.1:{self.port}/'
        link = str(work / 'minseg')
        ns = ['-r', f'__ns:={namespace}']
        self.processes = {}
        self.processes['pipeline'] = self._spawn(
            'pipeline', ['--ros-args', *ns, '-p', f'port:={link}', '-p', 'reconnect_period:=0.2',
                         '-p', f'nominal_rate:={rate}'])
        # a robot lying still (with the lab's 70-count gyro bias), so calibrate can measure
        self.processes['sim'] = self._spawn(
            'sim', ['--ros-args', *ns, '-p', f'link:={link}', '-p', f'rate:={rate}',
                    '-p', 'session:=still', '-p', 'still_duration:=3600.0'])
        self.processes['scope'] = self._spawn(
            'scope', ['--port', str(self.port), '--namespace', namespace, *scope_args])

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.work / f'{name}.log', 'w')
        return subprocess.Popen([sys.executable, '-m', f'minseg_tilt.{name}', *args],
                                stdout=log, stderr=subprocess.STDOUT, cwd=self.work,
                                env=child_environment(), start_new_session=True)

    def log(self, name: str) -> str:
        """Return what process ``name`` printed so far."""
        return (self.work / f'{name}.log').read_text()

    def wait_served(self, timeout: float = 60.0) -> None:
        """Wait until the scope answers on its port."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(self.url, timeout=2.0) as answer:
                    if answer.status == 200:
                        return
            except OSError:
                time.sleep(0.2)
        raise AssertionError('the scope did not serve its page:\n' + self.log('scope'))

    def close(self) -> dict[str, int]:
        """Stop every process with SIGINT (as Ctrl-C does); return their exit codes."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        codes = {}
        for name, process in self.processes.items():
            try:
                codes[name] = process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                codes[name] = process.wait()
        return codes
