"""
Screenshot of the live scope on ``./run demo``: the picture in docs/scope.md and the README.

Runs the demo (simulated MinSeg, the scripted lab session at 25 Hz) with its scope on a
free port, opens the page in a headless Chromium and saves it ``--after`` seconds into
the session (default 28 s: the robot swaying after standing up, Task 6).
"""

import argparse
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

import headless

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    """Run the demo, wait, save the page."""
    parser = argparse.ArgumentParser(prog='scope_screenshot', description=__doc__.split('\n')[1])
    parser.add_argument('--out', type=pathlib.Path, default=ROOT / 'docs' / 'images' / 'scope.png',
                        help='PNG to write (default docs/images/scope.png)')
    parser.add_argument('--after', type=float, default=28.0, help='seconds into the session')
    options = parser.parse_args()
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    out = tempfile.mkdtemp(prefix='scope_screenshot_')
    demo = subprocess.Popen([sys.executable, '-m', 'minseg_tilt.demo', '--out', out,
                             '--scope-port', str(port), '--duration', str(options.after + 10)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        for line in demo.stdout:
            if line.startswith('demo: simulated MinSeg'):  # printed as the sim starts
                break
        started = time.monotonic()
        browser = headless.browser(f'http://127.0.0.1:{port}/')
        time.sleep(max(options.after - (time.monotonic() - started), 0.0))
        options.out.parent.mkdir(parents=True, exist_ok=True)
        browser.save_screenshot(str(options.out))
        print(f'scope_screenshot: wrote {options.out}')
    finally:
        if browser is not None:
            browser.quit()
        if demo.poll() is None:
            demo.send_signal(signal.SIGINT)
        demo.communicate(timeout=60)


if __name__ == '__main__':
    main()
