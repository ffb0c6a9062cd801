"""Sim time from /clock's CDR (cndsc_runtime.sim_clock): a node's use_sim_time clock follows
/clock as with rclpy's own TimeSource, switches with use_sim_time at run time, and a node
that hands its own /clock on keeps one /clock subscription, not two."""

import json
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.graph

CLOCK_CHECK = textwrap.dedent('''
    import json, time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from cndsc_runtime import conversion
    from cndsc_runtime.messaging import DATA_QOS
    from cndsc_runtime.sim_clock import use_cdr_time_source

    rclpy.init()
    SIM_TIME = [Parameter('use_sim_time', value=True)]
    source = Node('clock_source')
    clock_pub = source.create_publisher(Clock, '/clock', DATA_QOS)
    own = Node('own', parameter_overrides=SIM_TIME)  # its time source subscribes
    use_cdr_time_source(own)
    shared = Node('shared', parameter_overrides=SIM_TIME)  # hands its own /clock on
    shared_source = use_cdr_time_source(shared, subscribe=False)
    shared.create_subscription(Clock, '/clock', shared_source.set_from_cdr, DATA_QOS,
                               raw=True)
    wall = Node('wall')  # use_sim_time false: no subscription, system time
    use_cdr_time_source(wall)
    executor = SingleThreadedExecutor()
    for node in (source, own, shared, wall):
        executor.add_node(node)

    def spin_until(condition, publish_ns=None):
        end = time.monotonic() + 30.0
        while not condition():
            assert time.monotonic() < end, 'timed out'
            if publish_ns is not None:
                clock_pub.publish(conversion.clock_cdr(publish_ns))
            executor.spin_once(timeout_sec=0.05)

    def ns(node):
        return node.get_clock().now().nanoseconds

    def near_system_time(node):
        return abs(ns(node) - time.time_ns()) < 10 ** 9

    result = {}
    spin_until(lambda: clock_pub.get_subscription_count() == 2)
    result['wall_on_system_time'] = near_system_time(wall)
    spin_until(lambda: ns(own) == ns(shared) == 12_345_678_901, 12_345_678_901)
    result['followed'] = [ns(own), ns(shared)]
    wall.set_parameters([Parameter('use_sim_time', value=True)])
    result['subscriptions_after_switch_on'] = clock_pub.get_subscription_count()
    spin_until(lambda: ns(wall) == 2_000_000_000, 2_000_000_000)
    result['switched_on'] = ns(wall)
    own.set_parameters([Parameter('use_sim_time', value=False)])
    result['subscriptions_after_switch_off'] = clock_pub.get_subscription_count()
    result['own_back_on_system_time'] = near_system_time(own)
    try:
        shared_source.set_from_cdr(b'\\x00\\x00\\x00\\x00')
    except ValueError as error:
        result['bad_cdr'] = str(error)
    print(json.dumps(result), flush=True)
    for node in (source, own, shared, wall):
        node.destroy_node()
    rclpy.try_shutdown()
''')


def test_cdr_time_source_is_a_use_sim_time_clock(ros_env, tmp_path):
    script = tmp_path / 'clock_check.py'
    script.write_text(CLOCK_CHECK)
    done = subprocess.run([sys.executable, str(script)], env=ros_env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result['wall_on_system_time']
    assert result['followed'] == [12_345_678_901, 12_345_678_901]
    # switched on at run time, 'wall' subscribes; 'shared' never adds one of its own
    assert result['subscriptions_after_switch_on'] == 3
    assert result['switched_on'] == 2_000_000_000
    assert result['subscriptions_after_switch_off'] == 2
    assert result['own_back_on_system_time']
    assert result['bad_cdr'] == 'not a little-endian CDR message with a header'
