"""
The scope's page (NiceGUI): scrolling plots, generated parameter controls, buttons.

Everything here runs on the web server's event loop and only reads the
:class:`~minseg_tilt.scope_node.ScopeNode`'s state or awaits the futures its methods return;
the node's executor runs on a thread of its own. Each browser tab gets its own timers.
"""

import asyncio
import math
import pathlib
from typing import Any

from minseg_tilt.core.estimators import time_constant
from minseg_tilt.core.frequency_response import amplitude_responses, crossover_frequency
from minseg_tilt.scope_controls import Control
from minseg_tilt.scope_jobs import bag_path_problem, Calibrator, default_bag_path, Recording
from minseg_tilt.scope_node import (Estimator, IMU_CHANNELS, ScopeNode, SERVICE_TIMEOUT,
                                    SetResult)
from nicegui import run, ui
import numpy as np

WINDOWS = (5, 10, 20, 30, 60)  # s the page offers
PLOT_PERIOD = 0.25  # s between plot updates
STATUS_PERIOD = 1.0  # s between diagnostics, control and Bode refreshes
LEVELS = {0: ('OK', 'positive'), 1: ('WARN', 'warning'), 2: ('ERROR', 'negative'),
          3: ('STALE', 'grey')}
BODE_POINTS = 200


def _line_chart(unit: str, classes: str) -> ui.echart:
    return ui.echart({
        'animation': False,
        'grid': {'left': 60, 'right': 20, 'top': 40, 'bottom': 40},
        'legend': {'top': 0, 'type': 'scroll'},
        'tooltip': {'trigger': 'axis'},
        'xAxis': {'type': 'value', 'min': -10, 'max': 0, 'name': 's', 'nameLocation': 'end'},
        'yAxis': {'type': 'value', 'name': unit, 'scale': True},
        'series': [],
    }).classes(f'w-full h-64 {classes}')


class Plots:
    """The three scrolling plots: angles (deg), rates (deg/s), accelerations (m/s²)."""

    def __init__(self, node: ScopeNode) -> None:
        self.node = node
        self.window = 10.0
        self.angles = _line_chart('deg', 'scope-angles')
        with ui.row().classes('w-full gap-4 text-sm scope-counts') as self.counts:
            pass
        with ui.row().classes('w-full no-wrap'):
            self.rates = _line_chart('deg/s', 'scope-rates')
            self.accelerations = _line_chart('m/s^2', 'scope-accelerations')

    def names(self) -> tuple[list[str], list[str], list[str]]:
        """Return the trace names of each plot."""
        node = self.node
        gyro = [f'{topic} {channel}' for topic in node.imu_topics
                for channel, _ in IMU_CHANNELS[:3]]
        accel = [f'{topic} {channel}' for topic in node.imu_topics
                 for channel, _ in IMU_CHANNELS[3:]]
        return sorted(node.tilt_topics), gyro, accel

    def update(self) -> None:
        """Send the last window of every trace to the browser."""
        for chart, names in zip((self.angles, self.rates, self.accelerations), self.names()):
            rendered = self.node.render(names, self.window)
            chart.options['xAxis']['min'] = -self.window
            chart.options['series'] = [
                {'name': name, 'type': 'line', 'showSymbol': False, 'data': rendered[name],
                 'lineStyle': {'width': 2.5 if name.endswith('/truth') else 1.2}}
                for name in names if name in rendered]
            chart.update()
        summary = self.node.trace_summary()
        self.counts.clear()
        with self.counts:
            for name in self.names()[0]:
                count, last = summary.get(name, (0, math.nan))
                ui.label(f'{name}: {count} samples, {last:.1f} deg').classes('scope-count')


class ParameterControl:
    """A slider and a number entry (or a switch, or a text entry) for one parameter."""

    def __init__(self, node: ScopeNode, estimator: Estimator, control: Control,
                 on_value=None) -> None:
        self.node, self.estimator, self.control = node, estimator, control
        self.on_value = on_value  # called with each value the node holds (for the Bode plot)
        self.synced = node.value(estimator, control.name)
        self._syncing = False
        self.slider = self.entry = None
        label = control.name + (' (read-only)' if control.read_only else '')
        with ui.column().classes('w-full gap-0'):
            with ui.row().classes('w-full items-center no-wrap'):
                ui.label(label).classes('w-44 font-mono text-sm').tooltip(
                    control.description + (f' ({control.constraints})'
                                           if control.constraints else ''))
                self._build()
            self.reason = ui.label('').classes('text-negative text-xs scope-reason').props(
                f'data-parameter={control.name}')
        if control.read_only:
            for element in (self.slider, self.entry):
                if element is not None:
                    element.disable()

    def _build(self) -> None:
        c, value = self.control, self.synced
        if c.kind in ('double', 'integer'):
            if c.has_range:
                self.slider = ui.slider(min=c.low, max=c.high, step=c.step,
                                        value=_clip(value, c.low, c.high),
                                        on_change=self._on_slider).classes('grow').props(
                                            f'data-parameter={c.name}')
            hint = f'{c.low:g} ... {c.high:g}' if c.has_range else ''
            self.entry = ui.number(value=value, format='%.6g').classes('w-36').props(
                f'dense outlined hide-bottom-space data-parameter={c.name} hint="{hint}"')
            self.entry.on('keydown.enter', self._on_entry)
            self.entry.on('blur', self._on_entry)
        elif c.kind == 'bool':
            self.entry = ui.switch(value=bool(value), on_change=self._on_switch).props(
                f'data-parameter={c.name}')
        elif c.kind == 'string':
            self.entry = ui.input(value=str(value)).classes('grow').props(
                f'dense outlined data-parameter={c.name}')
            self.entry.on('keydown.enter', self._on_entry)
        else:
            ui.label(repr(value)).classes('font-mono text-sm')

    def refresh(self) -> None:
        """Show a value the node took from elsewhere (another client, ``ros2 param set``)."""
        value = self.node.value(self.estimator, self.control.name)
        if value != self.synced:
            self._show(value)

    def _show(self, value: Any) -> None:
        self.synced = value
        self._syncing = True
        try:
            if self.slider is not None:
                self.slider.value = _clip(value, self.control.low, self.control.high)
            if self.entry is not None:
                self.entry.value = value
        finally:
            self._syncing = False
        if self.on_value is not None:
            self.on_value(value)

    async def _on_slider(self, event) -> None:
        if not self._syncing and event.value != self.synced:
            await self.apply(event.value)

    async def _on_switch(self, event) -> None:
        if not self._syncing and event.value != self.synced:
            await self.apply(event.value)

    async def _on_entry(self, _event=None) -> None:
        value = self.entry.value
        if value is None or value == '' or value == self.synced:
            return
        await self.apply(value)

    async def apply(self, value: Any) -> None:
        """Set ``value`` on the node; show its reason when refused and what it kept."""
        future = self.node.set_parameter(self.estimator, self.control.name, value)
        try:
            result = await asyncio.wait_for(asyncio.wrap_future(future), SERVICE_TIMEOUT)
        except asyncio.TimeoutError:
            result = SetResult(False, f'no answer from the node within {SERVICE_TIMEOUT:g} s',
                               self.node.value(self.estimator, self.control.name))
        if result.successful:
            self.reason.text = ''
        else:
            self.reason.text = f'refused: {result.reason}'
            ui.notify(f'{self.estimator.name}: {self.control.name} refused: {result.reason}',
                      type='negative')
        self._show(result.value)


def _clip(value: Any, low: float | None, high: float | None) -> Any:
    if low is None or high is None or not isinstance(value, (int, float)):
        return value
    return min(max(value, low), high)


class BodePlot:
    """|Ha| and |Hg| (dB) of eq. 3.3/3.4 for the estimator's α and Ts, and τ = α·Ts/(1−α)."""

    def __init__(self, node: ScopeNode, estimator: Estimator) -> None:
        self.node, self.estimator = node, estimator
        self.shown: tuple[float, float] | None = None
        self.label = ui.label('').classes('text-sm scope-tau')
        self.chart = ui.echart({
            'animation': False,
            'grid': {'left': 50, 'right': 20, 'top': 30, 'bottom': 40},
            'legend': {'top': 0},
            'xAxis': {'type': 'log', 'name': 'Hz', 'nameLocation': 'end'},
            'yAxis': {'type': 'value', 'name': 'dB', 'min': -60, 'max': 5},
            'series': [],
        }).classes('w-full h-56 scope-bode')

    def sample_time(self) -> tuple[float, str]:
        """Return Ts (s) and where it comes from: the parameter, else the imu stamps."""
        fixed = self.node.value(self.estimator, 'sample_time')
        if isinstance(fixed, float) and fixed > 0.0:
            return fixed, 'sample_time'
        return self.node.measured_sample_time(), 'measured from imu/data_raw'

    def update(self, alpha: Any = None) -> None:
        """Redraw for the node's α (or ``alpha``) and the current Ts, when either changed."""
        alpha = self.node.value(self.estimator, 'alpha') if alpha is None else alpha
        ts, source = self.sample_time()
        if not isinstance(alpha, float) or not 0.0 <= alpha <= 1.0:
            return
        if not (math.isfinite(ts) and ts > 0.0):
            self.label.text = f'alpha = {alpha:g}; Ts unknown until imu/data_raw arrives'
            return
        ts = float(f'{ts:.4g}')  # stamps jitter: redraw for a real change of rate only
        if self.shown == (alpha, ts):
            return
        self.shown = (alpha, ts)
        nyquist = 0.5 / ts
        frequencies = np.logspace(math.log10(nyquist) - 3.0, math.log10(nyquist), BODE_POINTS)
        ha, hg = amplitude_responses(alpha, ts, frequencies)
        tau = time_constant(alpha, ts)
        crossover = crossover_frequency(alpha, ts)
        self.label.text = (f'alpha = {alpha:g}, Ts = {ts:g} s ({source}): '
                           f'tau = alpha*Ts/(1-alpha) = {tau:.4g} s'
                           + (f', crossover {crossover:.3g} Hz' if math.isfinite(crossover)
                              else ', no crossover below Nyquist'))
        self.chart.options['xAxis'].update(min=float(frequencies[0]), max=nyquist)
        self.chart.options['series'] = [
            {'name': name, 'type': 'line', 'showSymbol': False,
             'data': [[round(f, 6), round(d, 3)] for f, d in zip(frequencies, _db(magnitude))]}
            for name, magnitude in (('|Ha| accelerometer', ha), ('|Hg| gyro', hg))]
        self.chart.update()


def _db(magnitude: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore'):
        return np.maximum(20.0 * np.log10(magnitude), -200.0)


class EstimatorCard:
    """One estimator: reset button, a control per parameter, the Bode plot beside α."""

    def __init__(self, node: ScopeNode, estimator: Estimator) -> None:
        self.node, self.estimator = node, estimator
        self.version, self.loads = estimator.version, estimator.loads
        self.bode = None
        with ui.card().classes('w-full scope-estimator').props(
                f'data-estimator={estimator.name}') as self.card:
            with ui.row().classes('w-full items-center'):
                ui.label(estimator.name).classes('text-lg font-bold')
                self.presence = ui.label('').classes('text-sm text-negative scope-presence')
                ui.button('reset', on_click=self.reset).props('outline dense').classes(
                    'scope-reset')
                self.status = ui.label('').classes('text-sm scope-reset-status')
            with ui.row().classes('w-full no-wrap items-start'):
                columns = 1 if 'alpha' in estimator.controls else 2  # else beside the Bode plot
                with ui.grid(columns=columns).classes('grow gap-x-8 gap-y-0'):
                    self.controls = []
                    for name in sorted(estimator.controls):
                        control = estimator.controls[name]
                        on_value = self._on_alpha if name == 'alpha' else None
                        self.controls.append(ParameterControl(node, estimator, control,
                                                              on_value))
                if 'alpha' in estimator.controls:
                    with ui.column().classes('w-2/5'):
                        self.bode = BodePlot(node, estimator)
                        self.bode.update()

    def _on_alpha(self, value: Any) -> None:
        if self.bode is not None:
            self.bode.update(value)

    async def reset(self) -> None:
        """Call ``~/reset`` and show the node's answer."""
        try:
            success, message = await asyncio.wait_for(
                asyncio.wrap_future(self.node.reset(self.estimator)), SERVICE_TIMEOUT)
        except asyncio.TimeoutError:
            success, message = False, f'no answer within {SERVICE_TIMEOUT:g} s'
        self.status.text = f'reset: {message}' if success else f'reset failed: {message}'
        ui.notify(f'{self.estimator.name}: {message}',
                  type='positive' if success else 'negative')

    def refresh(self) -> None:
        """Show values changed elsewhere; redraw the Bode plot when Ts moved."""
        self.presence.text = '' if self.estimator.present else 'not in the ROS graph now'
        if self.estimator.version != self.version:
            self.version = self.estimator.version
            for control in self.controls:
                control.refresh()
        if self.bode is not None:
            self.bode.update()


class Tools:
    """Calibrate and record: the package's commands as buttons."""

    def __init__(self, node: ScopeNode, calibrator: Calibrator, recordings: dict,
                 ros_args: list[str]) -> None:
        self.node, self.calibrator = node, calibrator
        self.recordings, self.ros_args = recordings, ros_args
        with ui.row().classes('w-full no-wrap items-start'):
            with ui.card().classes('w-1/2 scope-calibrate'):
                ui.label('Calibrate (robot flat, battery holder down, still)').classes(
                    'text-lg font-bold')
                with ui.row().classes('items-center'):
                    self.duration = ui.number('seconds', value=5.0, min=0.5, max=120.0,
                                              format='%.3g').classes('w-24')
                    self.measure_button = ui.button('measure', on_click=self.measure).classes(
                        'scope-measure')
                    self.apply_button = ui.button('apply to the estimators',
                                                  on_click=self.apply).classes('scope-apply')
                self.progress = ui.linear_progress(value=0.0, show_value=False)
                self.result = ui.label('').classes('font-mono text-xs whitespace-pre '
                                                   'scope-calibration')
            with ui.card().classes('w-1/2 scope-record'):
                ui.label('Record (rosbag2, mcap)').classes('text-lg font-bold')
                with ui.row().classes('w-full items-center no-wrap'):
                    self.path = ui.input('bag folder', value=str(default_bag_path())).classes(
                        'grow')
                    self.record_button = ui.button(
                        'start', on_click=self.toggle_recording).classes('scope-record-button')
                self.record_status = ui.label('').classes('font-mono text-xs '
                                                          'scope-record-status')
        self.refresh()

    async def measure(self) -> None:
        """Listen on a worker thread while the progress bar fills; show the values."""
        if self.calibrator.busy:
            return
        duration = float(self.duration.value or 5.0)
        self.result.text = 'listening ...'
        self.apply_button.disable()
        self.measure_button.disable()
        try:
            await run.io_bound(self.calibrator.measure, duration)
        finally:
            self.measure_button.enable()
        self.refresh()

    async def apply(self) -> None:
        """Set the measured values on the estimators; show each change."""
        self.apply_button.disable()
        await run.io_bound(self.calibrator.apply)
        self.refresh()

    async def toggle_recording(self) -> None:
        """Start a ``record`` process, or stop the running one with SIGINT."""
        recording = self.recordings.get('current')
        if recording is not None and recording.running:
            self.record_button.disable()
            await run.io_bound(recording.stop)
            self.record_button.enable()
            self.path.value = str(default_bag_path())
        else:
            path = pathlib.Path(self.path.value or str(default_bag_path())).expanduser()
            problem = bag_path_problem(path)
            if problem is not None:
                ui.notify(problem, type='negative')
                return
            self.recordings['current'] = Recording(path, self.ros_args)
        self.refresh()

    def refresh(self) -> None:
        """Show the calibration's progress and the recorder's state."""
        state = self.calibrator.state
        self.progress.value = state.progress
        if state.phase == 'listening':
            self.result.text = f'listening: {state.samples} samples'
        elif state.phase != 'idle':
            self.result.text = state.text
        if state.phase == 'measured':
            self.apply_button.enable()
        else:
            self.apply_button.disable()
        recording = self.recordings.get('current')
        if recording is None:
            self.record_status.text = 'not recording'
            self.record_button.text = 'start'
        else:
            where = f'{recording.path}: '
            self.record_status.text = where + recording.status
            self.record_button.text = 'stop' if recording.running else 'start'


class Diagnostics:
    """``/diagnostics`` as one coloured badge and message per status name."""

    def __init__(self, node: ScopeNode) -> None:
        self.node = node
        self.shown: list = []
        with ui.column().classes('w-full gap-1 scope-diagnostics') as self.box:
            pass

    def refresh(self) -> None:
        """Redraw when a level or message changed."""
        statuses = self.node.diagnostic_list()
        now = [(s.name, s.level, s.message) for s in statuses]
        if now == self.shown:
            return
        self.shown = now
        self.box.clear()
        with self.box:
            for name, level, message in now:
                word, color = LEVELS.get(level, (str(level), 'grey'))
                with ui.row().classes('items-center gap-2 scope-diagnostic'):
                    ui.badge(word, color=color).classes('w-16 justify-center')
                    ui.label(f'{name}: {message}').classes('text-sm')


def build(node: ScopeNode, calibrator: Calibrator, recordings: dict,
          ros_args: list[str]) -> None:
    """Build the page for one browser tab."""
    ui.page_title('minseg_tilt scope')
    with ui.row().classes('w-full items-center'):
        ui.label('minseg_tilt scope').classes('text-2xl font-bold')
        where = node.namespace_filter or 'every namespace'
        ui.label(f'estimators and tilt/* topics in {where}').classes('text-sm text-grey')
        ui.space()
        ui.label('window')
        window = ui.toggle({w: f'{w} s' for w in WINDOWS}, value=10).classes('scope-window')
    plots = Plots(node)
    window.on_value_change(lambda event: setattr(plots, 'window', float(event.value)))
    ui.label('Diagnostics').classes('text-lg font-bold')
    diagnostics = Diagnostics(node)
    estimators_box = ui.column().classes('w-full')
    cards: dict[str, EstimatorCard] = {}
    tools = Tools(node, calibrator, recordings, ros_args)

    def refresh() -> None:
        for index, estimator in enumerate(node.estimator_list()):
            card = cards.get(estimator.name)
            if card is not None and card.loads != estimator.loads:  # read again: restarted
                card.card.delete()
                card = None
            if card is None:
                with estimators_box:
                    cards[estimator.name] = card = EstimatorCard(node, estimator)
                card.card.move(estimators_box, target_index=index)
            else:
                card.refresh()
        diagnostics.refresh()
        tools.refresh()

    refresh()
    ui.timer(PLOT_PERIOD, plots.update)
    ui.timer(STATUS_PERIOD, refresh)
