"""The node's health on /diagnostics (the ROS convention)."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from cndsc_core import topics
from cndsc_runtime.messaging import wall_timer

__all__ = ['DiagnosticsReporter']


class DiagnosticsReporter:
    """Publish the node's health on /diagnostics (``diagnostic_msgs/DiagnosticArray``, the
    ROS convention that rqt_robot_monitor and Foxglove read) once every ``period_s``.

    Parameters
    ----------
    node : rclpy.node.Node
        Its ``diagnostics()`` returns (level, message, {key: value}), level one of
        ``DiagnosticStatus.OK / WARN / ERROR``.
    period_s : float
        Wall seconds between two reports.
    """

    def __init__(self, node, period_s=1.0):
        self._node = node
        self._publisher = node.create_publisher(DiagnosticArray, topics.ROS_DIAGNOSTICS.name,
                                                10)
        self._timer = wall_timer(node, period_s, self.publish)

    def publish(self):
        """One report of the node's current state."""
        level, message, values = self._node.diagnostics()
        report = DiagnosticArray()
        report.header.stamp = self._node.get_clock().now().to_msg()
        report.status = [DiagnosticStatus(
            level=level, name=self._node.get_fully_qualified_name(), message=message,
            hardware_id='cndsc', values=[KeyValue(key=k, value=str(v))
                                         for k, v in values.items()])]
        self._publisher.publish(report)
