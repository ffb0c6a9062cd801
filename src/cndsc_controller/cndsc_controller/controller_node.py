"""The controller node: hosts any controller of the registry (:mod:`cndsc_core.registry`).

Like controller_manager loading a controller by type name: the parameter ``controller`` is a
spec (a built-in kind such as ``dsc_pe``, an installed plugin's name, ``PATH.py:CLASS`` or
``module:CLASS``; default: the node's name, so ``-r __node:=dsc_pe`` runs DSC-PE) and the
node declares that controller's own parameters, with descriptors. The orchestrator names the
node after the controller, so a ``--params`` file's section for it is ``<name>:``.

For every step it pairs /plant/state and /reference of the same stamp t_k (ROS-free, in
:mod:`cndsc_controller.pairing`), calls the controller's ``step`` (:mod:`cndsc_core.controllers`),
and publishes /control (stamp t_k, effort [u_k]) and /controller/diagnostics (stamp t_k,
names per signal, frame_id = kind). In real time it answers the newest sample only: before
answering, a callback takes every message still pending in both subscriptions, so a backlog
is skipped (held, counted) instead of answered late one by one.
A state or reference left without its partner for ``step_timeout``, stamps off the
lockstep grid, or a diverging law stop the run (exit 1).

In a run with several controllers (``controllers``: standbys, shadows, a fallback;
:mod:`cndsc_core.switching`) the token in each state's header.frame_id says who commands the
step: the node's :class:`~cndsc_core.switching.Slot` decides whether it is fed, whether its
law starts again, and whether its answer goes to /control; every fed step's answer also goes
to its own /shadow/NAME/control and /shadow/NAME/diagnostics. A law that fails there
(raises, breaks the protocol, a non-finite u) is announced on /controller/failure before the
node stops, so that the fallback can take over the very step; the fallback, told so by the
plant, sends its answer of that step to /control.

The node is a managed (lifecycle) node, like a ros2_control controller: ``on_configure``
builds the law from its parameters, ``on_activate`` starts answering (and so publishing
/control), ``on_deactivate`` stops it. The standard lifecycle services (``~/get_state``,
``~/change_state``, ...) answer any client. A node started alone, as the orchestrator starts
it, configures and activates itself at once.
"""

import math
from time import monotonic as now

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import JointState

from cndsc_controller.pairing import StepPairing
from cndsc_core import protocol, registry, topics
from cndsc_core.checks import GraphFault, ParameterError
from cndsc_core.controllers import ControllerError
from cndsc_core.dsc import DivergenceError
from cndsc_core.rbf import CenterBoxWatch, center_box_line
from cndsc_core.schema import CONTROLLER_NODE, table
from cndsc_core.switching import Roster, Slot, Transfer, failure_notice, read_notice
from cndsc_core.timebase import period_ns, seconds
from cndsc_runtime import conversion
from cndsc_runtime.diagnostics import DiagnosticsReporter
from cndsc_runtime.handshake import ReadyAnnouncer, expected_subscribers, status
from cndsc_runtime.messaging import DATA_QOS, take_pending, wall_timer
from cndsc_runtime.parameters import declare_roles, declare_table, finish_parameters
from cndsc_runtime.process import RCLError, run_node
from cndsc_runtime.sim_clock import use_cdr_time_source


class ControlDiverged(GraphFault):
    """The law's states are no longer finite."""

    kind = 'divergence'


class ControllerNode(LifecycleNode):
    """The controller of the graph (role 'controller'); see the module docstring."""

    #: Its role in the graph (a bad parameter's 'fault' event names it).
    role = 'controller'

    def __init__(self, **node_options):
        super().__init__('controller', **node_options)
        self.active = False
        # rclpy 7.1 lets a transition that is not valid in the current state (asked by id)
        # raise out of ~/change_state's callback, which would end the node: refuse it, as
        # rclpy does a bad label.
        change_state = self._service_change_state.callback

        def refuse_invalid(request, response):
            try:
                return change_state(request, response)
            except RCLError:
                response.success = False
                return response
        self._service_change_state.callback = refuse_invalid
        use_cdr_time_source(self)
        own = dict(CONTROLLER_NODE)  # the spec first: it says which parameters follow
        text = declare_table(self, {'controller': own.pop('controller')},
                             controller=self.get_name())['controller']
        try:
            spec = registry.resolve(text)
        except ControllerError as error:
            raise ParameterError(f'controller: {error}') from None
        self.kind = spec.name
        p = declare_table(self, own)
        values = declare_table(self, table(*spec.parameters))
        self.step_timeout, self.inject_delay = p['step_timeout'], p['inject_delay_s']
        self.realtime = p['mode'] == 'realtime'
        roles = declare_roles(self)
        finish_parameters(self)
        self.slot = self._slot(p['controllers'], p['transfer'])
        self._configuration = (spec, p, values, roles)
        self._refusal = None
        # Started alone (no manager): configure and activate at once. What stopped the law
        # from being built (a bad parameter, a plugin's own error) is raised here, as it is:
        # rclpy's transition turns an exception into a bare ERROR.
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise self._refusal or GraphFault('controller: configuring failed')
        if self.slot is None or self.slot.role != 'standby':  # a standby waits, configured
            self.trigger_activate()

    def _slot(self, entries, transfer):
        """This controller's Slot in a run with several (None: it is the only one)."""
        entries = [entry for entry in entries if entry]
        transfer = Transfer.parse(transfer)
        roster = Roster.from_parameter(entries) if entries else None
        if roster is None or len(roster.members) < 2:
            return None
        try:
            role = roster.role(self.get_name())
        except KeyError:
            raise ParameterError(f'controllers: this node ({self.get_name()}) is not among '
                                 f'them ({", ".join(roster.names)})') from None
        if roster.fallback is not None:
            # The plant hands a silent step to the fallback after step_timeout: the halves
            # of the next step wait that long more here.
            self.step_timeout *= 2
        return Slot(self.get_name(), role, transfer)

    def on_configure(self, state):
        """Build the law from the parameters, and the node's publishers and subscriptions."""
        try:
            self._configure(*self._configuration)
        except Exception as error:  # raised again by __init__, or reported by the service
            self._refusal = error
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Answer the steps from now on (publish /control)."""
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Answer no more steps."""
        self.active = False
        return super().on_deactivate(state)

    def _configure(self, spec, p, values, roles):
        self.build = lambda: registry.host(spec, p['order'], values, p['rate'])
        self.controller, order = self.build()
        self.period_ns = period_ns(p['rate'])
        self.dt = seconds(self.period_ns)

        self.control_pub = self.create_publisher(JointState, topics.CONTROL.name, DATA_QOS)
        self.diagnostics_pub = self.create_publisher(JointState, topics.DIAGNOSTICS.name,
                                                     DATA_QOS)
        publishers = [(self.control_pub, expected_subscribers(topics.CONTROL, roles)),
                      (self.diagnostics_pub, expected_subscribers(topics.DIAGNOSTICS, roles))]
        self.tokens = {}  # ns -> the token of its state (a run with several controllers)
        self.last_answer = None  # (ns, control CDR, diagnostics CDR)
        self.takeover_ns = None  # the fallback: the step it commands from
        self.failed = ''  # why its law failed (a run with several controllers)
        if self.slot is not None:
            own = topics.member_topics(self.get_name())
            self.member_pubs = [self.create_publisher(JointState, t.name, DATA_QOS) for t in own]
            self.failure_pub = self.create_publisher(JointState, topics.FAILURE.name, DATA_QOS)
            publishers += [(pub, expected_subscribers(t, roles))
                           for pub, t in zip(self.member_pubs, own)]
            publishers.append((self.failure_pub, expected_subscribers(topics.FAILURE, roles)
                               - list(roles).count('controller')))
            if self.slot.role == 'fallback':
                self.create_subscription(JointState, topics.FAILURE.name, self.on_failure,
                                         DATA_QOS, raw=True)
        # raw: the values are read straight from the CDR (conversion.joint_state_values)
        self.state_sub = self.create_subscription(JointState, topics.STATE.name,
                                                  self.on_state, DATA_QOS, raw=True)
        self.reference_sub = self.create_subscription(JointState, topics.REFERENCE.name,
                                                      self.on_reference, DATA_QOS, raw=True)
        self.control_out = conversion.JointStateOut(['u'], frame_id=self.get_name())
        self.diagnostics_out = None  # the names are known after the first step
        self.pairing = StepPairing(self.period_ns, order, self.step_timeout,
                                   self.realtime, p['state_drops'])
        box = getattr(self.controller.law, 'center_box', None)
        self.box = None if box is None else CenterBoxWatch(*box)
        self.published = {pub.topic_name: 0 for pub, _ in publishers}
        self.ready = ReadyAnnouncer(self, 'controller', publishers)
        self.watchdog = wall_timer(self, 0.1, self.on_watchdog)
        self.health = DiagnosticsReporter(self)

    def on_state(self, data):
        if not self.active and self.slot is None:
            return
        ns, position, _, _ = conversion.received_joint_state(data, topics.STATE)
        if self.slot is not None:
            self.tokens[ns] = conversion.frame_id_of(data)
        if not self.realtime:
            self.answer(self.pairing.add_state(ns, position, now()))
            return
        self.pairing.add_state(ns, position, now(), pair=False)
        self.answer_newest()

    def on_reference(self, data):
        if not self.active and self.slot is None:
            return
        ns, position, velocity, _ = conversion.received_joint_state(data, topics.REFERENCE)
        if not self.realtime:
            self.answer(self.pairing.add_reference(ns, position, velocity, now()))
            return
        self.pairing.add_reference(ns, position, velocity, now(), pair=False)
        self.answer_newest()

    def answer_newest(self):
        """Real time: take every half still pending in the two subscriptions (the executor
        would otherwise hand them over one callback at a time, each answered late), then
        answer the newest complete step only."""
        wall = now()
        for data in take_pending(self.state_sub):
            ns, position, _, _ = conversion.received_joint_state(data, topics.STATE)
            if self.slot is not None:
                self.tokens[ns] = conversion.frame_id_of(data)
            self.pairing.add_state(ns, position, wall, pair=False)
        for data in take_pending(self.reference_sub):
            ns, position, velocity, _ = conversion.received_joint_state(data, topics.REFERENCE)
            self.pairing.add_reference(ns, position, velocity, wall, pair=False)
        self.answer(self.pairing.newest())

    def answer(self, pair):
        """Compute and publish u of a step whose state and reference are both in."""
        if pair is None or self.failed:
            return
        ns, decision = pair.ns, None
        if self.slot is not None:
            token = self.tokens.pop(ns, '')
            for old in [stamp for stamp in self.tokens if stamp < ns]:
                del self.tokens[old]
            decision = self.slot.decide(token)
            # Its lifecycle state follows the run: active while fed, inactive while not.
            if decision.feed != self.active:
                (self.trigger_activate if decision.feed else self.trigger_deactivate)()
            if not decision.feed:
                return
            if decision.reset:  # its law starts again from its initial state
                self.controller, _ = self.build()
        if self.slot is None:
            self.compute(pair, ns)
            return
        try:
            self.compute(pair, ns, decision)
        except GraphFault as fault:  # the law failed: the run goes on without it
            self.fail(ns, fault)

    def compute(self, pair, ns, decision=None):
        """Step the law on the pair and publish its answer (see :meth:`answer`)."""
        t, x, y_r, dy_r = pair.sample
        try:
            if pair.skipped and not (decision and decision.reset):
                # Steps with no state here (skipped by the plant or dropped as late):
                # advance the law's states over them with the last sample held.
                self.controller.hold(*pair.held, pair.skipped, self.dt)
            u, values = self.controller.step(t, x, y_r, dy_r, self.dt)
            if self.box is not None:
                self.box.update(x)
        except DivergenceError as error:
            raise ControlDiverged(f'control diverged at t = {t:.6f} s: {error}') from None
        except ControllerError as error:
            raise GraphFault(str(error)) from None
        except ParameterError:
            raise
        except Exception as error:
            if self.slot is None:
                raise
            # A law's own exception, in a run where the fallback may take over: a fault.
            raise GraphFault(f'{type(error).__name__}: {error}') from None
        names = self.controller.diagnostic_names
        if not math.isfinite(sum(values)):  # a NaN or inf among them (or a sum that overflows)
            bad = [name for name, value in zip(names, values) if not math.isfinite(value)]
            if bad:
                raise ControlDiverged(f'{bad[0]} is not finite at t = {t:.6f} s')
        if self.inject_delay:
            until = now() + self.inject_delay
            while now() < until:
                pass
        if self.diagnostics_out is None:
            self.diagnostics_out = conversion.JointStateOut(names, frame_id=self.kind)
        control = self.control_out.fill(ns, effort=(u,))
        diagnostics = self.diagnostics_out.fill(ns, values)
        if decision is not None:
            for pub, message in zip(self.member_pubs, (control, diagnostics)):
                pub.publish(message)
                self.published[pub.topic_name] += 1
            self.last_answer = (ns, control, diagnostics)
            if not (decision.commands or self.takeover_ns == ns):
                return
        self.publish_command(control, diagnostics)

    def publish_command(self, control, diagnostics):
        """/control and /controller/diagnostics of a step this controller commands (with
        several controllers /control only: each one's diagnostics are on its own topic,
        their names differ from kind to kind)."""
        self.control_pub.publish(control)
        self.published[topics.CONTROL.name] += 1
        if self.slot is None:
            self.diagnostics_pub.publish(diagnostics)
            self.published[topics.DIAGNOSTICS.name] += 1

    def fail(self, ns, fault):
        """This law failed on the step at ``ns``: say so on /controller/failure (the plant
        hands over to the fallback, or stops the run if it commanded and there is none), to
        the orchestrator and in the log; answer nothing more, inactive."""
        cause = f'{getattr(fault, "kind", "fault")}: {fault}'
        notice = conversion.JointStateOut((), frame_id=failure_notice(self.get_name(), cause))
        self.failure_pub.publish(notice.fill(ns))
        self.published[topics.FAILURE.name] += 1
        self.failed = cause
        self.get_logger().error(f'failed at step {ns // self.period_ns}: {cause}')
        status(protocol.MemberFailed(node=self.get_name(), step=ns // self.period_ns,
                                     cause=cause))
        if self.active:
            self.trigger_deactivate()

    def on_failure(self, data):
        """The fallback: the plant hands it the step of a failure; it sends its answer of
        that step to /control (now, or once it has it)."""
        _, fallback, _ = read_notice(conversion.frame_id_of(data))
        if fallback != self.get_name():
            return
        ns = conversion.received_joint_state(data, topics.FAILURE)[0]
        self.takeover_ns = ns
        if self.last_answer is not None and self.last_answer[0] == ns:
            self.publish_command(*self.last_answer[1:])

    def on_watchdog(self):
        """A half older than step_timeout means its partner was lost: stop."""
        self.pairing.check_timeout(now())

    def diagnostics(self):
        """/diagnostics: steps answered and held; a warning once the states left the RBF
        center box."""
        # rclpy 7.1's LifecycleNode has no public getter of its state.
        values = {'controller': self.kind, 'lifecycle': self._state_machine.current_state[1],
                  **({} if self.slot is None else {'role': self.slot.role,
                                                   'commanding': self.slot.named_last}),
                  'answered_steps': self.pairing.answered_steps,
                  'held_steps': self.pairing.skipped_steps}
        box = {} if self.box is None else self.box.report()
        if box:
            values['center_box'] = center_box_line(box)
            return DiagnosticStatus.WARN, 'states outside the RBF center box', values
        return DiagnosticStatus.OK, 'running', values

    def close(self):
        """Report the published counts, and warn if the states left the center box."""
        box = {} if self.box is None else self.box.report()
        if box:
            self.get_logger().warning(f'states left the RBF center box: '
                                      f'{center_box_line(box)}')
        status(protocol.Counts(role='controller', published=self.published,
                               held_steps=self.pairing.skipped_steps,
                               answered_steps=self.pairing.answered_steps,
                               last_answered_step=self.pairing.last_step, center_box=box))


def main(args=None):
    """Entry point ``controller_node``."""
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
