"""
Diagnostics of the live nodes on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

Each node reports once every DIAGNOSTIC_PERIOD s. A report is made of findings, each with a
level; the status takes the worst level and says every finding in words. The thresholds
below are the ones docs/live.md documents.
"""

from collections.abc import Callable, Iterable, Mapping
import dataclasses

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

DIAGNOSTIC_PERIOD = 1.0  # s between reports
NO_FRAME_TIMEOUT = 3.0  # s of bytes without a valid frame (or of silence) before a WARN
RATE_TOLERANCE = 0.2  # measured sample rate off the nominal one by more: WARN
CRC_FAILURE_FRACTION = 0.01  # CRC failures per decoded frame in one period above this: WARN

OK = DiagnosticStatus.OK[0]
WARN = DiagnosticStatus.WARN[0]
ERROR = DiagnosticStatus.ERROR[0]


@dataclasses.dataclass(frozen=True)
class Finding:
    """One thing a report says, with its level (OK, WARN or ERROR)."""

    level: int
    message: str


def summarize(findings: Iterable[Finding], healthy: str) -> tuple[int, str]:
    """Return the worst level and the messages of the findings at that level or above WARN."""
    findings = list(findings)
    level = max((f.level for f in findings), default=OK)
    if level == OK:
        return OK, healthy
    return level, '; '.join(f.message for f in findings if f.level >= WARN)


def make_status(name: str, hardware_id: str, findings: Iterable[Finding], healthy: str,
                values: Mapping[str, object]) -> DiagnosticStatus:
    """Return the DiagnosticStatus of one report; ``values`` become its key/value pairs."""
    level, message = summarize(findings, healthy)
    return DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=key, value=_text(value)) for key, value in values.items()])


def _text(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


class DiagnosticsPublisher:
    """Publish one node's status on ``/diagnostics`` every DIAGNOSTIC_PERIOD s."""

    def __init__(self, node: Node, report: Callable[[], DiagnosticStatus]) -> None:
        """Call ``report()`` (which returns a DiagnosticStatus) on a timer of ``node``."""
        self._node = node
        self._report = report
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._timer = node.create_timer(DIAGNOSTIC_PERIOD, self.publish)

    def publish(self) -> None:
        """Publish a report now."""
        array = DiagnosticArray(status=[self._report()])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)
