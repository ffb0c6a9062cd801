"""Plant simulator node: a strict-feedback plant (2)/(46), in lockstep or in real time.

The stepping itself is ROS-free (:mod:`cndsc_plant.stepping`); this node declares the
parameters, publishes what the stepper says and hands it each /control.

Lockstep (``mode: lockstep``, deterministic): step k publishes /clock, /plant/state and
/plant/truth stamped t_k = k·dt, waits for the /control stamped t_k, integrates to t_{k+1}
with u held (RK4, ``substeps``); k = 0..N. A /control that does not come within
``step_timeout``, a wrong stamp, or a non-finite value stops the run (exit 1).

Real time (``mode: realtime``): x(0) is published as in lockstep, and the wall clock
starts at t_0, when u_0 arrives (a u_0 that does not come within ``step_timeout`` is a
fault). Then the spin loop waits for the next tick t_0 + k·dt on the steady clock
(``poll``: the executor's own wait with a timeout, so a /control wakes it early and a tick
costs no timer thread); each tick integrates the elapsed step(s) with the newest /control
received and publishes the state of the tick, stamped k·dt = time since start. Freshness of
the applied control, latency, jitter and overruns (:mod:`cndsc_plant.timing`) go live to
/plant/timing and into the final report.

With several controllers (``controllers``, :mod:`cndsc_core.switching`) the plant's input
stage decides who commands each step (:class:`~cndsc_core.switching.Selector`: the switch
schedule ``switches``, live switches, a blend's ramp) and says so in the token each state
carries in header.frame_id; it takes each step's u from the controller(s) the step names
(:class:`~cndsc_core.switching.ControlMixer`). When the commanding controller fails (its
notice on /controller/failure; in lockstep no /control within ``step_timeout``; in real
time a control staler than the watchdog allows) the fallback commands from that step on.

Only the run's controllers command the plant: a /control whose header.frame_id is not the
commanding controller's, and any publisher of /control from another node (seen on the ROS
graph), is refused and named: in lockstep a fault, in real time a warning, counted.

Either way the node is the graph's driver: it starts step 0 only when every other node has
announced on /cndsc/ready that its publishers are matched and its own publishers have all
their subscriptions (/plant/state also ``wait_for_subscribers`` from outside the graph).
"""

from time import monotonic as now

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cndsc_core import protocol, topics
from cndsc_core.actuator import limits_from_parameters
from cndsc_core.builders import plant_from_parameters
from cndsc_core.checks import GraphFault, ParameterError
from cndsc_core.disturbances import Disturbances, Link
from cndsc_core.schema import DISTURBANCE_PARAMETERS, PLANT_NODE
from cndsc_core.simulate import sample_count
from cndsc_core.switching import (
    ControlMixer,
    Roster,
    Selector,
    Transfer,
    parse_switches,
    read_notice,
    takeover_notice,
)
from cndsc_core.timebase import period_ns, seconds
from cndsc_plant.manager import ControllerManager
from cndsc_plant.stepping import STEPPERS, StaleControlFault, StepTimeoutFault
from cndsc_plant.timing import TIMING_NAMES
from cndsc_runtime import conversion
from cndsc_runtime.diagnostics import DiagnosticsReporter
from cndsc_runtime.driver import Driver, StartGate
from cndsc_runtime.handshake import expected_subscribers, status
from cndsc_runtime.messaging import DATA_QOS, READY_QOS, wall_timer
from cndsc_runtime.parameters import declare_roles, declare_table, finish_parameters
from cndsc_runtime.process import SPIN_SLICE_S, run_node

#: /diagnostics warns below this share of fresh controls (real time).
FRESH_WARNING = 0.9
#: What rclpy names an endpoint whose node the graph does not know yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: Lockstep: wall time [s] a refused /control waits for the ROS graph to name its node.
REFUSAL_NAMING_S = 2.0
#: Names of /plant/applied (effort) and /plant/link (position).
APPLIED_NAMES = ('u_applied', 'd', 'u_commanded', 'saturated')
LINK_NAMES = ('state_dropped', 'control_arrived', 'state_source_step')
#: The gate's entry for an external controller: its /control publisher, matched.
EXTERNAL_CONTROL = f'{topics.CONTROL.name} publisher (the external controller)'


class PlantNode(Node):
    """The plant of the graph (role 'plant'); see the module docstring."""

    #: Its role in the graph (a bad parameter's 'fault' event names it).
    role = 'plant'

    def __init__(self, **node_options):
        super().__init__('plant', **node_options)
        p = declare_table(self, PLANT_NODE)
        rate, duration, substeps, mode = (p[name] for name in ('rate', 'duration', 'substeps',
                                                                'mode'))
        step_timeout, clock_every = p['step_timeout'], p['clock_period_steps']
        self.start_timeout = p['start_timeout']
        watchers, external = p['wait_for_subscribers'], p['external_controller']
        control_timeout = p['control_timeout_steps']
        disturbances = Disturbances.from_parameters(
            **{name: p[name] for name in DISTURBANCE_PARAMETERS})
        roles = declare_roles(self)
        finish_parameters(self)
        self.roles = roles
        plant, x = plant_from_parameters(p)
        n = plant.order
        limits, bounds = limits_from_parameters(p, n)
        period = period_ns(rate)
        steps = sample_count(duration, seconds(period))
        # Actuator limits go through the link too: /plant/applied records what they did.
        link = (Link(disturbances.realise(n, steps, seconds(period)),
                     limits.actuator(seconds(period)) if limits.active else None)
                if disturbances.active or limits.active else None)
        self.stepper = STEPPERS[mode](
            plant, x, period, steps, substeps, clock_every, step_timeout,
            log=self.get_logger().error, link=link, control_timeout_steps=control_timeout,
            bounds=bounds)
        self.paced = self.stepper.paced  # real time: run_nodes calls poll()
        self._team(p, steps, period, mode == 'realtime')
        state_names = conversion.state_names(n)
        self.state_out = conversion.JointStateOut(state_names)
        self.measured_out = conversion.JointStateOut(state_names)
        self.truth_out = conversion.JointStateOut(conversion.truth_names(n))
        self.applied_out = conversion.JointStateOut(APPLIED_NAMES)
        self.link_out = conversion.JointStateOut(LINK_NAMES)

        self.clock_pub = self.create_publisher(Clock, topics.CLOCK.name, DATA_QOS)
        self.state_pub = self.create_publisher(JointState, topics.STATE.name, DATA_QOS)
        self.truth_pub = self.create_publisher(JointState, topics.TRUTH.name, DATA_QOS)
        self.timing_pub = None if self.stepper.stats is None else self.create_publisher(
            JointState, topics.TIMING.name, DATA_QOS)
        self.disturbance_pubs = None
        watched = [(self.clock_pub, topics.CLOCK), (self.state_pub, topics.STATE),
                   (self.truth_pub, topics.TRUTH)]
        if link is not None:
            self.disturbance_pubs = {topic.name: self.create_publisher(
                JointState, topic.name, DATA_QOS) for topic in topics.DISTURBANCE_TOPICS}
            watched += [(self.disturbance_pubs[t.name], t) for t in topics.DISTURBANCE_TOPICS]
        self.control_sub = self.create_subscription(JointState, topics.CONTROL.name,
                                                    self.on_control, DATA_QOS, raw=True)
        if self.mixer is not None:
            self.failure_pub = self.create_publisher(JointState, topics.FAILURE.name, DATA_QOS)
            self.create_subscription(JointState, topics.FAILURE.name, self.on_failure,
                                     DATA_QOS, raw=True)
            watched.append((self.failure_pub, topics.FAILURE))
            if self.mixer.selector.transfer.kind == 'blend':  # the incoming u of a ramp
                for name in self.mixer.selector.roster.names:
                    self.create_subscription(
                        JointState, topics.member_topics(name)[0].name,
                        lambda data, name=name: self.on_control(data, name), DATA_QOS,
                        raw=True)
        self.create_subscription(String, topics.READY.name, self.on_ready, READY_QOS)
        self.watched = [pub for pub, _ in watched]
        needed = {pub.topic_name: expected_subscribers(topic, roles) for pub, topic in watched}
        if self.mixer is not None:  # of the controllers, only the fallback hears a failure
            needed[topics.FAILURE.name] -= roles.count('controller') - (
                self.mixer.selector.roster.fallback is not None)
        if link is not None:  # the controller reads /plant/measured instead (remapped)
            needed[topics.STATE.name] = expected_subscribers(
                topics.STATE, [role for role in roles if role != 'controller'])
        needed[topics.STATE.name] += watchers
        announcing = [role for role in roles if role != 'plant']
        self.external = external
        if external:  # an external controller is seen on the ROS graph, not on /cndsc/ready
            needed[EXTERNAL_CONTROL] = 1
            needed[topics.CLOCK.name] = expected_subscribers(  # it need not be on sim time
                topics.CLOCK, [role for role in roles if role != 'controller'])
            announcing = [role for role in announcing if role != 'controller']
        notes = {topics.STATE.name: f'; {watchers} of them from outside the graph: '
                 'wait_for_subscribers'} if watchers else {}
        self.driver = Driver(StartGate(needed, announcing, self.start_timeout, now(), notes),
                             self.stepper.steps, 1.0 / self.stepper.dt, status)
        self.published = {pub.topic_name: 0 for pub in self.watched}
        self.timer = wall_timer(self, 0.02, self.on_tick)
        self.last_timing = None
        self.health = DiagnosticsReporter(self)

    def _team(self, p, steps, period, realtime):
        """The run's controllers: who may publish /control, and, with several, the input
        stage that switches between them."""
        entries = [entry for entry in p['controllers'] if entry]
        roster = Roster.from_parameter(entries) if entries else None
        transfer = Transfer.parse(p['transfer'])
        schedule = [s for s in p['switches'] if s]
        self.allowed = (None if roster is None or p['external_controller']
                        else set(roster.names))
        self.mixer = None
        self.refused = {}  # node or frame_id -> /control messages refused
        self.unnamed_refusal = None  # lockstep: (when, line) of a refusal not yet named
        self.state_outs = {}  # token -> JointStateOut of /plant/state (and measured)
        self.lost = []  # the controllers that failed or ended, for the report
        self.seen_members = set()  # shadows and fallback whose publisher has been seen
        if roster is None or len(roster.members) < 2:
            if schedule:
                raise ParameterError(f'switches: {schedule[0]}: a switch needs two or more '
                                     'controllers (controllers)')
            return
        switches = parse_switches(schedule, seconds(period), steps, roster, transfer,
                                  'switches')
        self.mixer = ControlMixer(Selector(roster, switches, transfer, seconds(period)),
                                  realtime, period)
        # The manager's services: a node of its own, spun with this one (process.run_nodes).
        self.companions = [ControllerManager(self.mixer.selector)]

    def destroy_node(self):
        for companion in getattr(self, 'companions', ()):
            companion.destroy_node()
        return super().destroy_node()

    def token_out(self, out, token):
        """``out`` (a state's JointStateOut) with ``token`` as its frame_id."""
        if self.mixer is None:
            return out
        key = (id(out), token)
        if key not in self.state_outs:
            self.state_outs[key] = conversion.JointStateOut(out.names, frame_id=token)
        return self.state_outs[key]

    def refuse(self, who, what, named=True):
        """A /control from outside the run: a fault in lockstep, counted in real time.
        ``named``: ``who`` is the node; else (a message's frame_id) a lockstep fault waits up
        to REFUSAL_NAMING_S on the tick for the ROS graph to name the node."""
        self.refused[who] = self.refused.get(who, 0) + 1
        if self.stepper.paced and self.refused[who] > 1:
            return  # counted; the line (a ROS graph query) only once, not at every step
        line = (f'{topics.CONTROL.name} refused: {what}; publishers of '
                f'{topics.CONTROL.name}: {self.control_publishers()}')
        if not self.stepper.paced:
            if named:
                raise GraphFault(line)
            self.unnamed_refusal = self.unnamed_refusal or (now(), line)
            return
        self.get_logger().warning(line)

    def check_publishers(self):
        """Every publisher of /control on the ROS graph must be a controller of the run."""
        if self.allowed is None:
            return
        for info in self.get_publishers_info_by_topic(topics.CONTROL.name):
            if info.node_name == UNKNOWN_NODE:  # discovered, not yet named: named later
                continue
            if info.node_name not in self.allowed and info.node_name not in self.refused:
                self.refuse(info.node_name, f'node {info.node_namespace.rstrip("/")}/'
                            f'{info.node_name} publishes it and is not a controller of the run '
                            f'({", ".join(sorted(self.allowed))})')

    def watch_members(self):
        """A shadow or the fallback whose own publisher left the ROS graph (its process
        ended) is reported lost: it is never waited for."""
        if self.mixer is None:
            return
        gone = {failure['name'] for failure in self.lost}
        for member in self.mixer.selector.roster.members:
            if not member.fed_always or member.name in gone:
                continue
            alive = self.count_publishers(topics.member_topics(member.name)[0].name)
            if alive:
                self.seen_members.add(member.name)
            elif member.name in self.seen_members:
                k = max(self.stepper.k, 0)
                cause = (f'its {topics.member_topics(member.name)[0].name} publisher left '
                         'the ROS graph (its process ended)')
                self.lost.append({'step': k, 'name': member.name, 'cause': cause})
                self.get_logger().warning(f'{member.role} {member.name} lost at step {k}: '
                                          f'{cause}')

    def on_failure(self, data):
        """A controller's failure notice: the fallback takes over if it was commanding."""
        failed, fallback, cause = read_notice(conversion.frame_id_of(data))
        if fallback is not None:  # the plant's own take-over notice
            return
        ns = conversion.received_joint_state(data, topics.FAILURE)[0]
        self.lost.append({'step': ns // self.stepper.period_ns, 'name': failed,
                          'cause': cause})
        if failed in self.mixer.named(ns) or (self.stepper.paced
                                              and failed == self.mixer.selector.current):
            if not self.take_over(ns, failed, cause):
                raise GraphFault(f'controller {failed} failed at step '
                                 f'{ns // self.stepper.period_ns} and the run has no fallback '
                                 f'(--fallback): {cause}')
        else:
            self.get_logger().warning(f'controller {failed} failed at step '
                                      f'{ns // self.stepper.period_ns}: {cause}')

    def take_over(self, ns, failed, cause):
        """The fallback commands from the step at ``ns`` on; False when there is none."""
        fallback = self.mixer.take_over(ns, failed, cause)
        if fallback is None:
            return False
        k = ns // self.stepper.period_ns
        self.get_logger().warning(f'{failed} failed at step {k} (t = {seconds(ns):.6f} s): '
                                  f'{cause}; the fallback {fallback} takes over')
        notice = conversion.JointStateOut((), frame_id=takeover_notice(failed, fallback, cause))
        self.failure_pub.publish(notice.fill(ns))
        self.published[topics.FAILURE.name] += 1
        return True

    def on_ready(self, message):
        self.driver.gate.announced(message.data)

    def on_tick(self):
        """Start when matched; watch the step timeout; report progress."""
        t = now()
        stepper = self.stepper
        if self.unnamed_refusal:  # the graph names the node, or the line goes as it is
            self.check_publishers()
            if t - self.unnamed_refusal[0] > REFUSAL_NAMING_S:
                raise GraphFault(self.unnamed_refusal[1])
        if not stepper.started:
            matched = {pub.topic_name: pub.get_subscription_count() for pub in self.watched}
            if self.external:
                matched[EXTERNAL_CONTROL] = self.control_sub.get_publisher_count()
            if self.driver.try_start(t, matched):
                self.check_publishers()
                stepper.start(t)
                self.publish_step()
            return
        if not stepper.awaiting_control:  # a running real-time clock reports from poll()
            return
        try:
            stepper.check_timeout(t)
        except StepTimeoutFault as fault:
            commanding = self.mixer.named(stepper.ns) if self.mixer is not None else ()
            if not commanding or not self.take_over(stepper.ns, commanding[0], str(fault)):
                raise
            stepper.sent_at = t  # the fallback's answer has its own step_timeout
        self.report_progress(t)

    def report_progress(self, t):
        """Every 0.5 s: progress to the orchestrator and, in real time, /plant/timing."""
        if not self.driver.progress_due(t):
            return
        self.check_publishers()
        self.watch_members()
        stepper = self.stepper
        summary = stepper.live_timing()
        self.last_timing = summary
        if summary is not None:
            self.timing_pub.publish(conversion.joint_state(
                stepper.ns, TIMING_NAMES, [summary[n] for n in TIMING_NAMES]))
        self.driver.report_progress(t, stepper.k, since=stepper.started_at)

    def publish_step(self):
        """Publish /plant/state, /clock (when the schedule says) and /plant/truth of t_k; with
        disturbances /plant/measured too, unless the link drops it. In lockstep a dropped
        state is answered by no /control: the held input is applied and the next step
        published at once."""
        stepper = self.stepper
        while True:
            ns, x = stepper.ns, stepper.x
            sample = None if stepper.link is None else stepper.deliver()
            # What the controller reads first: it is the critical path of the step.
            token = '' if self.mixer is None else self.mixer.announce(ns)
            state_out = self.token_out(self.state_out, token)
            if stepper.link is None:
                self.state_pub.publish(state_out.fill(ns, x))
            elif sample is not None:
                self.publish(topics.MEASURED, self.token_out(self.measured_out, token).fill(
                    ns, sample))
            if stepper.link is not None:
                self.state_pub.publish(state_out.fill(ns, x))
            if stepper.state_sent(now()):
                self.clock_pub.publish(conversion.clock_cdr(ns))
                self.published[topics.CLOCK.name] += 1
            self.truth_pub.publish(self.truth_out.fill(ns, stepper.truth()))
            self.published[topics.STATE.name] += 1
            self.published[topics.TRUTH.name] += 1
            stepper.check_bounds()
            if stepper.link is None or sample is not None or stepper.ticking:
                return
            more = stepper.dropped()
            self.publish_link_records()
            if not more:
                return

    def publish(self, topic, message):
        """Publish on a disturbance topic and count it."""
        self.disturbance_pubs[topic.name].publish(message)
        self.published[topic.name] += 1

    def publish_link_records(self):
        """/plant/applied and /plant/link of the steps the link has applied since."""
        for record in self.stepper.link_records:
            self.publish(topics.APPLIED, self.applied_out.fill(
                record.ns, effort=(record.u_applied, record.d, record.u_commanded,
                                   float(record.saturated))))
            self.publish(topics.LINK, self.link_out.fill(
                record.ns, (record.state_dropped, record.control_arrived,
                            record.state_source)))
        self.stepper.link_records.clear()

    def finish(self):
        """Report 'done' once, when the last step is over; returns whether it is."""
        if self.stepper.done:
            self.driver.finish(now(), since=self.stepper.started_at,
                               realtime=self.stepper.report().get('realtime'))
        return self.stepper.done

    def poll(self):
        """Real time: run the tick if it is due; the spin loop then waits until the next."""
        stepper = self.stepper
        if not stepper.ticking:
            return SPIN_SLICE_S
        t = now()
        try:
            advanced = stepper.advance(t)
        except StaleControlFault as fault:
            commanding = self.mixer.selector.current if self.mixer is not None else None
            if commanding is None or not self.take_over(stepper.ns, commanding, str(fault)):
                raise StaleControlFault(f'{fault}; {topics.CONTROL.name} from '
                                        f'{self.control_publishers()}').with_statistics(
                                            fault.statistics) from None
            # The fallback's first commanded control may take the periods any control may.
            stepper.watch_from_step = stepper.k + stepper.control_timeout_steps
            advanced = stepper.advance(t)
        if stepper.link_records:
            self.publish_link_records()
        if advanced:
            self.publish_step()
            if self.finish():
                return SPIN_SLICE_S
            # Right after a tick: the report uses the slack of the period, not a tick's time.
            self.report_progress(t)
            t = now()
        return stepper.wait_s(t)

    def control_publishers(self):
        """The nodes publishing /control, by name (for a fault line)."""
        names = sorted({info.node_name for info in
                        self.get_publishers_info_by_topic(topics.CONTROL.name)})
        return ', '.join(names) or 'no publisher'

    def on_control(self, data, member=None):
        """Hand u to the stepper (from the controller(s) commanding its step); publish the
        step it makes (or finish). ``member``: a controller's own topic (a blend's incoming
        u)."""
        ns, _, _, effort = conversion.received_joint_state(data, topics.CONTROL)
        if member is not None and member not in self.mixer.named(ns)[1:]:
            return  # a controller's own topic counts only for a blend's incoming u
        if self.allowed is not None:
            name = member or conversion.frame_id_of(data)
            if name not in (self.allowed or ()):
                self.refuse(name or "''", f'frame_id {name!r} is not a controller of the run '
                            f'({", ".join(sorted(self.allowed or ()))}); a stray publisher',
                            named=False)
                return
            if self.mixer is not None:
                if len(effort) != 1:
                    raise GraphFault(f'{topics.CONTROL.name} from {name} has effort '
                                     f'{list(effort)}; expected one value u')
                try:
                    mixed = self.mixer.receive(name, ns, effort[0])
                except ValueError as error:
                    self.refuse(name, str(error))
                    return
                if mixed is None:
                    return
                ns, effort = mixed[0], (mixed[1],)
        publish = self.stepper.control(ns, list(effort), now())
        if self.stepper.link_records:
            self.publish_link_records()
        if publish:
            self.publish_step()
        self.finish()

    def diagnostics(self):
        """/diagnostics: where the run is and, in real time, its live timing."""
        stepper = self.stepper
        values = {'mode': type(stepper).__name__.removesuffix('Stepper').lower(),
                  'step': max(stepper.k, 0), 'steps': stepper.steps,
                  'sim_time_s': max(stepper.k, 0) * stepper.dt}
        if self.last_timing:
            values.update({name: self.last_timing[name] for name in TIMING_NAMES})
        warning = self.team_diagnostics(values)
        if warning:
            return DiagnosticStatus.WARN, warning, values
        if not stepper.started:
            return DiagnosticStatus.OK, 'waiting for the graph to match', values
        fresh = (self.last_timing or {}).get('fresh_control_ratio', 1.0)
        if fresh < FRESH_WARNING:
            return DiagnosticStatus.WARN, f'fresh control {100 * fresh:.1f} %', values
        return DiagnosticStatus.OK, 'done' if stepper.done else 'running', values

    def team_diagnostics(self, values):
        """/diagnostics of the controllers: who commands, switches, fail-overs and refused
        /control (the warning line, '' for none)."""
        if self.refused:
            values['refused_control'] = ', '.join(f'{who}: {n}' for who, n in
                                                  sorted(self.refused.items()))
        if self.mixer is None:
            return f'/control refused from {values["refused_control"]}' if self.refused else ''
        events = self.mixer.selector.events
        values.update(commanding=self.mixer.selector.current, switches=len(events))
        failovers = [event for event in events if event['cause'] != 'scheduled']
        for event in failovers:
            values[f'fail_over_step_{event["step"]}'] = (f'{event["from"]} -> {event["to"]}: '
                                                         f'{event["cause"]}')
        for failure in self.lost:
            values[f'failed_{failure["name"]}'] = f'step {failure["step"]}: {failure["cause"]}'
        if failovers:
            last = failovers[-1]
            return (f'fallback {last["to"]} took over from {last["from"]} at step '
                    f'{last["step"]}')
        if self.lost:
            return f'controller {self.lost[-1]["name"]} failed at step {self.lost[-1]["step"]}'
        return f'/control refused from {values["refused_control"]}' if self.refused else ''

    def close(self):
        """Report the published counts (the orchestrator checks them against the bag), and
        in a run with several controllers the switches and failures."""
        team = None
        if self.mixer is not None or self.refused:
            team = {'switches': [] if self.mixer is None else self.mixer.selector.events,
                    'failures': self.lost, 'refused_control': dict(self.refused),
                    **({} if self.mixer is None or not self.mixer.realtime
                       else {'ignored_controls': self.mixer.ignored})}
        status(protocol.Counts(role='plant', published=self.published, controllers=team))


def main(args=None):
    """Entry point ``plant_node``."""
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
