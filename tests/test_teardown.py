"""A node's exit after its spin loop (cndsc_runtime.process.run_node): never stuck in teardown.

Each case runs a real rclpy process: a minimal node that faults at its first poll (exit
code 1), once with a normal teardown and once with a ``destroy_node`` that never returns,
standing for a DDS teardown that hangs: the node must still exit, with its code, once the
watchdog's limit is up. A hang lasts ``HANG_S``, far beyond every bound a test waits, so a
test whose node waited it out fails by its timeout; no test asserts how fast a node ends.
"""

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cndsc_runtime import dds, process

#: How long [s] a stand-in for a hang blocks.
HANG_S = 600
#: At most this long [s] a test waits for its node to exit.
WAIT_S = 120

NODE = textwrap.dedent('''
    import sys, time
    from rclpy.node import Node
    from cndsc_core.checks import GraphFault
    from cndsc_runtime import process
    from cndsc_runtime.parameters import finish_parameters
    process.TEARDOWN_LIMIT_S = 1.0

    class FaultingNode(Node):
        paced = True  # the spin loop calls poll()

        def __init__(self):
            super().__init__('faulting')
            finish_parameters(self)

        def poll(self):
            raise GraphFault('first poll')

        def close(self):
            print('closed', flush=True)

        def destroy_node(self):
            if {stuck}:
                time.sleep({hang})
            super().destroy_node()

    sys.exit(process.run_node(FaultingNode))
''')


@pytest.mark.graph
@pytest.mark.parametrize('stuck', [False, True], ids=['normal', 'stuck'])
def test_a_stuck_teardown_still_exits_with_the_code(stuck, ros_env):
    result = subprocess.run([sys.executable, '-c', NODE.format(stuck=stuck, hang=HANG_S)],
                            env=ros_env, capture_output=True, text=True, timeout=WAIT_S,
                            stdin=subprocess.DEVNULL)
    assert result.returncode == 1, result.stderr
    assert '[FaultingNode]: FAULT: first poll' in result.stderr
    assert people(result.stdout) == ['closed']  # close() runs before the watchdog
    abandoned = 'FaultingNode: shutting down took more than 1.0 s' in result.stderr
    assert abandoned == stuck, result.stderr
    if stuck:
        assert 'in destroy_node' in result.stderr  # the stacks say where it hung


@pytest.mark.graph
def test_a_hung_exit_time_clean_up_ends_by_sigalrm(ros_env):
    """After the teardown the node exits through the interpreter's and Fast DDS's exit-time
    clean-up, bounded by EXIT_LIMIT_S: an atexit handler that never returns stands for a
    hang there, which SIGALRM must end."""
    hung_at_exit = f'import atexit, time\natexit.register(time.sleep, {HANG_S})\n'
    started = time.monotonic()
    result = subprocess.run([sys.executable, '-c',
                             hung_at_exit + NODE.format(stuck=False, hang=HANG_S)],
                            env=ros_env, capture_output=True, text=True, timeout=WAIT_S,
                            stdin=subprocess.DEVNULL)
    elapsed = time.monotonic() - started
    assert result.returncode == -signal.SIGALRM, result.stderr
    assert '[FaultingNode]: FAULT: first poll' in result.stderr
    assert people(result.stdout) == ['closed']
    assert elapsed >= process.EXIT_LIMIT_S, elapsed  # SIGALRM came at the limit, not before


def test_the_nodes_fastdds_profile_unless_the_user_has_one(monkeypatch, tmp_path):
    for name in dds.PROFILE_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    dds.use_fastdds_profile()
    ours = dds.os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']
    assert ours == str(dds.FASTDDS_PROFILE)
    assert '<heartbeatPeriod><sec>0</sec><nanosec>500000000</nanosec>' in Path(ours).read_text()
    for name in dds.PROFILE_VARIABLES:
        for other in dds.PROFILE_VARIABLES:
            monkeypatch.delenv(other, raising=False)
        monkeypatch.setenv(name, str(tmp_path / 'mine.xml'))
        dds.use_fastdds_profile()
        assert [dds.os.environ.get(n) for n in dds.PROFILE_VARIABLES
                if n != name] == [None], name
        assert dds.os.environ[name] == str(tmp_path / 'mine.xml')


def people(stdout):
    """The lines of ``stdout`` that are not the orchestrator's CNDSC status lines."""
    return [line for line in stdout.splitlines() if not line.startswith('CNDSC ')]


STOPPED_BY_SIGNAL = textwrap.dedent('''
    import sys, time
    from rclpy.node import Node
    from cndsc_runtime import process
    from cndsc_runtime.parameters import finish_parameters

    class WaitingNode(Node):
        def __init__(self):
            super().__init__('waiting')
            finish_parameters(self)
            print('spinning', flush=True)

        def close(self):
            print('closed', flush=True)

        def destroy_node(self):
            print('destroying', flush=True)
            time.sleep({hang})

    sys.exit(process.run_node(WaitingNode))
''')


def stop_by_signal(signum, env):
    """Start a WaitingNode, send ``signum`` once it spins; (exit code, stdout, stderr, seconds
    from the signal to the exit)."""
    with subprocess.Popen([sys.executable, '-c', STOPPED_BY_SIGNAL.format(hang=HANG_S)],
                          env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          stdin=subprocess.DEVNULL) as child:
        lines = iter(child.stdout.readline, '')
        first = next(line for line in lines if not line.startswith('CNDSC '))  # status lines
        assert first == 'spinning\n'
        child.send_signal(signum)
        sent = time.monotonic()
        stdout, stderr = child.communicate(timeout=WAIT_S)
        # What the node printed, without its status lines (the orchestrator's channel).
        printed = ''.join(line for line in stdout.splitlines(True)
                          if not line.startswith('CNDSC '))
        return child.returncode, printed, stderr, time.monotonic() - sent


@pytest.mark.graph
def test_sigint_bounds_a_stuck_teardown(ros_env):
    """SIGINT, the orderly stop: the teardown that hangs is given TEARDOWN_LIMIT_S, then the
    node exits 0 all the same (close() ran before)."""
    code, stdout, stderr, elapsed = stop_by_signal(signal.SIGINT, ros_env)
    limit = process.TEARDOWN_LIMIT_S
    assert code == 0, stderr
    assert stdout == 'closed\ndestroying\n'
    assert f'WaitingNode: shutting down took more than {limit} s' in stderr
    assert elapsed >= limit, elapsed  # the teardown had its limit


@pytest.mark.graph
def test_sigterm_closes_and_exits_without_teardown(ros_env):
    """SIGTERM (the orchestrator's stop when a node has died): close(), then exit 0 at once;
    the teardown, which would hang here, is not even tried."""
    code, stdout, stderr, _elapsed = stop_by_signal(signal.SIGTERM, ros_env)
    assert code == 0, stderr
    assert stdout == 'closed\n'  # no 'destroying': the teardown was not called
    assert 'shutting down took' not in stderr
