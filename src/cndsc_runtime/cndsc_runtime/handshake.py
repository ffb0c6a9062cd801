"""The node's side of the start-up handshake and of the orchestrator's channel: the
``CNDSC {json}`` status lines (:mod:`cndsc_core.protocol`) on stdout, and the announcement on
/cndsc/ready once every publisher is matched."""

from std_msgs.msg import String

from cndsc_core import protocol, topics
from cndsc_runtime.messaging import READY_QOS, wall_timer

__all__ = ['status', 'expected_subscribers', 'ReadyAnnouncer']


def status(event):
    """Print the status line of ``event`` (a :mod:`cndsc_core.protocol` event) for the
    orchestrator (stdout, flushed)."""
    print(protocol.encode(event), flush=True)


def expected_subscribers(topic, roles):
    """Subscriptions ``topic`` has in a graph of ``roles`` (from the topic table; a role
    listed k times, as 'controller' is in a run of k controllers, counts k times)."""
    return sum(list(roles).count(role) for role in topic.subscribers)


class ReadyAnnouncer:
    """Announce on /cndsc/ready once every publisher of a node is matched.

    Parameters
    ----------
    node : rclpy.node.Node
    role : str
        The node's role ('reference', 'controller', 'recorder').
    publishers : list of (publisher, int)
        Each publisher with the number of matched subscriptions it must reach.
    until : callable, optional
        A further condition, checked with the publishers (e.g. the recorder's live viewer).
    """

    def __init__(self, node, role, publishers, until=None):
        self._node = node
        self._role = role
        self._publishers = publishers
        self._until = until
        self._ready_publisher = node.create_publisher(String, topics.READY.name, READY_QOS)
        self._timer = wall_timer(node, 0.02, self._check)

    def _check(self):
        if all(pub.get_subscription_count() >= count for pub, count in self._publishers) \
                and (self._until is None or self._until()):
            self._ready_publisher.publish(String(data=self._role))
            self._timer.cancel()
            status(protocol.Ready(role=self._role))
