"""Reference generator node: y_r(t_k) and dy_r/dt(t_k) on /reference, one per plant step.

The node follows /plant/state (reading only its stamp). With ``lookahead_steps`` = 1 (the
default) it publishes the reference of t_{k+1} as soon as it sees the state of t_k — the
lockstep period is fixed, so t_{k+1} is known — which takes this node off the critical
path of a step: the controller already holds y_r(t_{k+1}) when x(t_{k+1}) arrives. With 0
it answers each state with the reference of the same stamp. Either way exactly one
/reference is published for every t_k, k = 0..N.
"""

from rclpy.node import Node
from sensor_msgs.msg import JointState

from cndsc_core.checks import ParameterError
from cndsc_core.experiment import build_reference
from cndsc_core.reference import REFERENCE_KINDS
from cndsc_core.simulate import sample_count
from cndsc_graph import conversion, topics
from cndsc_graph.node_support import (
    DATA_QOS,
    GraphFault,
    ReadyAnnouncer,
    declare,
    declare_roles,
    expected_subscribers,
    finish_parameters,
    run_node,
    status,
)

#: Parameters of each reference kind (the others must not be set).
KIND_PARAMETERS = {
    'sine': ('amplitude', 'frequency', 'phase', 'offset'),
    'sum_of_sines': ('amplitudes', 'frequencies', 'phases', 'offset'),
    'filtered_step': ('amplitude', 'step_time', 'bandwidth', 'offset'),
}


class ReferenceNode(Node):
    """The reference generator (role 'reference'); see the module docstring."""

    def __init__(self):
        super().__init__('reference')
        kind = declare(self, 'kind', 'sine', 'reference signal', choices=list(REFERENCE_KINDS))
        values = {
            'amplitude': declare(self, 'amplitude', 1.0, 'amplitude A / step height'),
            'frequency': declare(self, 'frequency', 1.0, 'angular frequency ω [rad/s] (sine)',
                                 1e-9, 1e9),
            'phase': declare(self, 'phase', 0.0, 'phase [rad] (sine)'),
            'offset': declare(self, 'offset', 0.0, 'constant offset'),
            'amplitudes': declare(self, 'amplitudes', [1.0, 0.5], 'A_j (sum_of_sines)'),
            'frequencies': declare(self, 'frequencies', [1.0, 2.0],
                                   'ω_j [rad/s] (sum_of_sines)', 1e-9, 1e9),
            'phases': declare(self, 'phases', [0.0, 0.0], 'φ_j [rad] (sum_of_sines)'),
            'step_time': declare(self, 'step_time', 1.0, 'step time t0 [s] (filtered_step)',
                                 0.0, 1e9),
            'bandwidth': declare(self, 'bandwidth', 2.0,
                                 'filter corner ω [rad/s] (filtered_step)', 1e-9, 1e9),
        }
        rate = declare(self, 'rate', 1000.0, 'step rate of the plant [Hz]', 1.0, 1e6)
        duration = declare(self, 'duration', 20.0, 'simulated time [s]', 1e-6, 1e6)
        self.lookahead = declare(self, 'lookahead_steps', 1,
                                 'publish y_r(t_{k+1}) on x(t_k) (1) or y_r(t_k) (0)', 0, 1)
        self.realtime = declare(self, 'mode', 'lockstep', 'lockstep or realtime (the plant '
                                'may skip steps: follow it)',
                                choices=['lockstep', 'realtime']) == 'realtime'
        roles = declare_roles(self)
        finish_parameters(self)
        for name in values:
            if name in self._parameter_overrides and name not in KIND_PARAMETERS[kind]:
                raise ParameterError(f'{name}: not a parameter of reference kind {kind!r} '
                                     f'(it takes {", ".join(KIND_PARAMETERS[kind])})')
        self.signal = build_reference(kind, **{p: values[p] for p in KIND_PARAMETERS[kind]})
        self.period_ns = conversion.period_ns(rate)
        self.dt = conversion.seconds(self.period_ns)
        self.steps = sample_count(duration, self.dt)
        self.publisher = self.create_publisher(JointState, topics.REFERENCE.name, DATA_QOS)
        self.create_subscription(JointState, topics.STATE.name, self.on_state, DATA_QOS,
                                 raw=True)
        self.published = 0
        self.next_k = 0
        self.ready = ReadyAnnouncer(self, 'reference', [
            (self.publisher, expected_subscribers(topics.REFERENCE, roles))])

    def publish(self, k):
        """Publish y_r and dy_r/dt of t_k."""
        if k != self.next_k and not (self.realtime and k > self.next_k):
            raise GraphFault(f'reference for step {k} requested, next is {self.next_k}')
        ns = k * self.period_ns
        # t_k = k · dt, computed exactly as the in-process loop does (not ns · 1e-9, which
        # can differ in the last bit and make the graph differ from the loop by ~1e-9 in u).
        y_r, dy_r = self.signal(k * self.dt)
        self.publisher.publish(conversion.joint_state(ns, ['yr'], [y_r], [dy_r]))
        self.published += 1
        self.next_k = k + 1

    def on_state(self, data):
        """On x(t_k): publish y_r(t_k) (first step / no lookahead) and y_r(t_{k+1})."""
        ns = conversion.stamp_ns_from_cdr(data)
        k, remainder = divmod(ns, self.period_ns)
        if remainder:
            raise GraphFault(f'/plant/state stamp {ns} ns is not a multiple of the period '
                             f'{self.period_ns} ns (rate mismatch between plant and reference)')
        if k == self.next_k or (self.realtime and k > self.next_k):
            self.publish(k)
        if self.lookahead and k + 1 <= self.steps:
            self.publish(k + 1)

    def close(self):
        """Report the published count."""
        status('counts', role='reference', published={topics.REFERENCE.name: self.published})


def main(args=None):
    """Entry point ``reference_node``."""
    return run_node(ReferenceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
