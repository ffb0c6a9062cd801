"""cndsc_core.protocol: every event survives its status line; a foreign line is none; a
malformed status line is an error that says what is wrong; a bad parameter's fault leads the
orchestrator to the section that set it."""

import dataclasses
import json

import pytest

from cndsc_core import protocol
from cndsc_core.checks import ParameterError
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import with_origin

#: One of each event, with every optional field set where it has one.
EVENTS = [
    protocol.Parameters(node='plant', rmw='rmw_fastrtps_cpp', values={'rate': 1000.0,
                                                                     'x0': [0.1, 0.2]}),
    protocol.Ready(role='reference'),
    protocol.Started(steps=1000, rate_hz=1000.0),
    protocol.Progress(step=500, sim_time=0.5, wall_time=0.61),
    protocol.Done(steps=1000, wall_time=1.2),
    protocol.Done(steps=1000, wall_time=1.2, realtime={'fresh_control_ratio': 0.99}),
    protocol.Counts(role='plant', published={'/plant/state': 1001}),
    protocol.Counts(role='recorder', recorded={'/clock': 3}, bag='/tmp/bag',
                    drained_at_stop=2, lost={'/clock': 1}),
    protocol.Counts(role='controller', published={'/control': 1001}, held_steps=0,
                    answered_steps=1001, last_answered_step=1000, center_box={}),
    protocol.Recorded(recorded={'/clock': 4}),
    protocol.Failed(node='controller'),
    protocol.MemberFailed(node='dsc_pe', step=300, cause='fault: RuntimeError: broke'),
    protocol.Fault(kind='step_timeout', node='plant', message='no /control for step 3'),
    protocol.Fault(kind='stale_control', node='plant', message='stale',
                   statistics={'last_fresh_step': 12}),
    protocol.Fault(kind='bad_parameter', node=None, message='x0: must be ...', role='plant',
                   parameter='x0'),
    protocol.Scheduling(nodes=['plant'], threads=[{'tid': 1, 'comm': 'python',
                                                   'policy': 'SCHED_OTHER', 'priority': 0}]),
    protocol.Skeleton(steps=1000, steps_per_s=2500.0),
    protocol.Pingpong(result={'status': 'ok', 'p50_us': 80.5, 'lost': 0}),
]


def test_every_event_class_is_covered():
    assert {type(event) for event in EVENTS} == set(protocol.EVENTS.values())


@pytest.mark.parametrize('event', EVENTS, ids=lambda e: e.name)
def test_an_event_round_trips_through_its_line(event):
    line = protocol.encode(event)
    assert line.startswith('CNDSC ') and '\n' not in line
    assert protocol.decode(line + '\n') == event


@pytest.mark.parametrize('event', EVENTS, ids=lambda e: e.name)
def test_the_wire_is_flat_json_with_the_event_name(event):
    """As the logs always had it: key 'event' is the name, the fields beside it, an optional
    field that is None left out."""
    wire = json.loads(protocol.encode(event)[len('CNDSC '):])
    assert wire.pop('event') == event.name
    if isinstance(event, protocol.Pingpong):
        assert wire == event.result
    else:
        assert wire == {f.name: getattr(event, f.name) for f in dataclasses.fields(event)
                        if getattr(event, f.name) is not None
                        or f.default is dataclasses.MISSING}


def test_a_fault_line_reads_as_before():
    line = protocol.encode(protocol.Fault(kind='disk_full', node='recorder', message='full'))
    assert line == ('CNDSC {"event": "fault", "kind": "disk_full", "node": "recorder", '
                    '"message": "full"}')


@pytest.mark.parametrize('line', ['', 'up\n', '[INFO] [1.5] [plant]: CNDSC started',
                                  'CNDSC_STOP_ON_STDIN=1', ' CNDSC {"event": "ready"}'])
def test_a_line_that_is_not_a_status_line_is_none(line):
    assert protocol.decode(line) is None


@pytest.mark.parametrize('line, message', [
    ('CNDSC {"event": "started", "steps": 3', 'status line is not JSON'),
    ('CNDSC [1, 2]', 'status line is not a JSON object'),
    ('CNDSC {"steps": 3}', "status line with unknown event None"),
    ('CNDSC {"event": "finished"}', "status line with unknown event 'finished' (events: "
                                    "parameters, ready, started,"),
    ('CNDSC {"event": "started", "steps": 3}', "event 'started': missing field 'rate_hz'"),
    ('CNDSC {"event": "ready", "role": "plant", "colour": "red"}',
     "event 'ready': unknown field 'colour' (fields: role)"),
    ('CNDSC {"event": "fault", "kind": "oops", "node": "plant", "message": "x"}',
     "event 'fault': kind 'oops' is none of divergence, stale_control,"),
])
def test_a_malformed_status_line_is_an_error_saying_what(line, message):
    with pytest.raises(protocol.ProtocolError) as error:
        protocol.decode(line)
    assert str(error.value).startswith(message)


def test_fault_kinds_are_unique_and_hold_the_supervisors():
    assert len(set(protocol.FAULT_KINDS)) == len(protocol.FAULT_KINDS)
    assert {'divergence', 'stale_control', 'violation', 'step_timeout', 'disk_full',
            'bad_parameter', 'fault', 'node_died', 'count_mismatch',
            'interrupted'} == set(protocol.FAULT_KINDS)


@pytest.mark.parametrize('message, parameter', [
    ('x0: must have 2 entries (got [1])', 'x0'),
    ('gamma[1]: must be > 0.0 (got -1.0)', 'gamma'),
    ('rate: 100.0 Hz gives dt = 0.01 s, but ...', 'rate'),
])
def test_a_parameter_error_names_its_declared_parameter(message, parameter):
    assert ParameterError(message).parameter == parameter


@pytest.mark.parametrize('role, section', [('plant', 'plant'), ('controller', 'dsc_pe')])
def test_a_bad_parameter_fault_finds_the_section_that_set_it(tmp_path, role, section):
    """By the fault's role and parameter (the controller's section is its name), not by
    the words of the error line."""
    params = tmp_path / 'bad.yaml'
    params.write_text(f'{section}:\n  ros__parameters:\n    x0: [1.0]\n')
    fault = {'kind': 'bad_parameter', 'node': None, 'message': 'x0: ...', 'role': role,
             'parameter': 'x0'}
    message = 'node stopped ...; its last words:\n[SomeNode]: bad parameter: x0: ...'
    run = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, out=tmp_path / 'run',
                         params=[params]).resolve()
    assert with_origin(message, fault, run) == f'{message} (set in {params}, section {section})'
    assert with_origin(message, dict(fault, parameter='rate'), run) == message
    assert with_origin(message, None, run) == message
