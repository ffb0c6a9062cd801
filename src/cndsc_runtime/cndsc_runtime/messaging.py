"""How cndsc nodes exchange messages: the QoS profiles of the data topics and of the ready
handshake, taking what a subscription holds, and wall-clock timers."""

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['DATA_QOS', 'READY_QOS', 'take_pending', 'wall_timer']

#: Every data topic, publishers and subscriptions (the recorder's too): reliable, volatile.
#: The depth bounds how far a slow reader (the recorder, under load) may fall behind before
#: KEEP_LAST drops samples it has not acknowledged: 20000 is 20 s of lag at 1 kHz.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: The ready handshake: latched, so a late subscriber still hears it.
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


def take_pending(subscription):
    """Every raw message waiting in ``subscription``'s reader, oldest first, taken as the
    executor takes them (rclpy's Executor; the executor then finds nothing for their
    events)."""
    taken = []
    with subscription.handle:
        while True:
            message = subscription.handle.take_message(subscription.msg_type, True)
            if message is None:
                return taken
            taken.append(message[0])


def wall_timer(node, period_s, callback):
    """A timer on the steady wall clock, whatever the node's use_sim_time."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
