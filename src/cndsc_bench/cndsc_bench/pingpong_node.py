"""Raw rclpy ping-pong between two processes: the floor a node graph's step rate is held to.

The ping side publishes ``sensor_msgs/msg/JointState`` (3 values) on ``/bench/ping``; the
echo side republishes every message it receives on ``/bench/pong`` from inside its
subscription callback; the ping side sends the next ping from inside its pong callback, so
one round trip is in flight at a time. Each side is its own process, started and stopped by
:mod:`cndsc_bench.pingpong`: ``python -m cndsc_bench.pingpong_node {ping,echo} ...``. The ping
side reports its result as one ``CNDSC {"event": "pingpong", ...}`` status line.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

from cndsc_core import protocol
from cndsc_core.timebase import NS_PER_S
from cndsc_runtime.handshake import status

#: "events_spin" is EventsExecutor driven by plain spin() (no timeout), which runs no
#: callbacks in rclpy 7.1: it exercises the hang detection.
VARIANTS = ("single", "events", "multi", "events_spin")
QOS_CHOICES = ("reliable:10", "reliable:1", "best_effort:10")
PING_TOPIC = "/bench/ping"
PONG_TOPIC = "/bench/pong"
#: A ping is given up on (and a fresh one sent) after this long without its pong.
RESEND_AFTER_S = 0.25
MATCH_TIMEOUT_S = 15.0


def parse_qos(qos: str) -> tuple[str, int]:
    """'reliable:10' -> ('reliable', 10)."""
    reliability, _, depth = qos.partition(":")
    if reliability not in ("reliable", "best_effort"):
        raise ValueError(f"unknown reliability {reliability!r}")
    return reliability, int(depth or 10)


def _make_qos(reliability: str, depth: int):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=(
            ReliabilityPolicy.RELIABLE
            if reliability == "reliable"
            else ReliabilityPolicy.BEST_EFFORT
        ),
    )


def _make_executor(variant: str):
    if variant == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    if variant in ("events", "events_spin"):
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if variant == "multi":
        from rclpy.executors import MultiThreadedExecutor

        return MultiThreadedExecutor()
    raise ValueError(f"unknown variant {variant!r}")


def _percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return float("nan")
    idx = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[idx]


def _spin(executor, variant: str) -> None:
    """Spin until shutdown. EventsExecutor (rclpy 7.1) runs no callbacks while it waits
    without a timeout, so it is spun in bounded slices."""
    if variant != "events":
        executor.spin()
        return
    import rclpy
    from rclpy.task import Future

    never = Future()
    while rclpy.ok():
        executor.spin_until_future_complete(never, timeout_sec=1.0)


# --------------------------------------------------------------------------- echo side


def _echo_main(variant: str, reliability: str, depth: int) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    qos = _make_qos(reliability, depth)
    pub = node.create_publisher(JointState, PONG_TOPIC, qos)

    def on_ping(msg: JointState) -> None:
        pub.publish(msg)

    node.create_subscription(JointState, PING_TOPIC, on_ping, qos)
    executor = _make_executor(variant)
    executor.add_node(node)
    try:
        _spin(executor, variant)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- ping side


def _wait_matched(pub, sub, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1:
            return True
        time.sleep(0.02)
    return False


def _ping_main(
    variant: str,
    count: int,
    warmup: int,
    reliability: str,
    depth: int,
    timeout_s: float,
    echo_variant: str,
) -> dict:
    """Run the ping side in this process (the echo side runs in another)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    result: dict = {
        "variant": variant,
        "echo_variant": echo_variant,
        "reliability": reliability,
        "depth": depth,
        "count": count,
        "warmup": warmup,
        "domain_id": int(os.environ.get("ROS_DOMAIN_ID", "0")),
        "status": "error",
    }
    rclpy.init()
    node = rclpy.create_node("bench_ping")
    qos = _make_qos(reliability, depth)
    pub = node.create_publisher(JointState, PING_TOPIC, qos)

    total = warmup + count
    state = {"seq": 0, "sent_ns": 0, "received": 0, "lost": 0, "t0": 0.0, "cpu0": 0.0}
    rtts_us: list[float] = []
    done = Future()
    finished = threading.Event()
    msg = JointState()
    msg.name = ["j0", "j1", "j2"]
    msg.position = [0.0, 0.0, 0.0]
    msg.velocity = [0.0, 0.0, 0.0]
    msg.effort = [0.0, 0.0, 0.0]

    def send() -> None:
        state["seq"] += 1
        msg.header.stamp.sec = state["seq"]
        state["sent_ns"] = time.perf_counter_ns()
        pub.publish(msg)

    def on_pong(pong: JointState) -> None:
        now = time.perf_counter_ns()
        if pong.header.stamp.sec != state["seq"]:
            return  # a stale pong for a ping already given up on
        state["received"] += 1
        n = state["received"]
        if n == warmup:
            state["t0"] = time.perf_counter()
            state["cpu0"] = time.process_time()
        elif n > warmup:
            rtts_us.append((now - state["sent_ns"]) / 1000.0)
        if n >= total:
            state["t1"] = time.perf_counter()
            state["cpu1"] = time.process_time()
            done.set_result(True)
            finished.set()
            return
        send()

    def on_timer() -> None:
        if done.done() or state["sent_ns"] == 0:
            return
        if time.perf_counter_ns() - state["sent_ns"] > RESEND_AFTER_S * NS_PER_S:
            if state["received"] >= warmup:
                state["lost"] += 1
            send()

    sub = node.create_subscription(JointState, PONG_TOPIC, on_pong, qos)
    executor = _make_executor(variant)
    executor.add_node(node)
    try:
        if not _wait_matched(pub, sub, MATCH_TIMEOUT_S):
            result["status"] = "no match"
            return result
        # Matching is seen per side; give the echo side a moment to match too.
        time.sleep(0.2)
        node.create_timer(RESEND_AFTER_S / 2, on_timer)
        if warmup == 0:
            state["t0"] = time.perf_counter()
            state["cpu0"] = time.process_time()
        send()
        if variant == "events":
            # A finite timeout is required, see _spin().
            executor.spin_until_future_complete(done, timeout_sec=timeout_s)
        else:
            spinner = threading.Thread(target=executor.spin, daemon=True)
            spinner.start()
            finished.wait(timeout_s)
            executor.shutdown(timeout_sec=2.0)
            spinner.join(timeout=2.0)
        if not done.done():
            result["status"] = "timeout"
            result["received"] = state["received"]
            result["resent"] = state["lost"]
            measured = len(rtts_us)
            if measured:
                rtts_us.sort()
                result.update(
                    partial_round_trips_per_s=round(
                        measured / (time.perf_counter() - state["t0"]), 1
                    ),
                    partial_p50_us=round(_percentile(rtts_us, 0.50), 1),
                    partial_p99_us=round(_percentile(rtts_us, 0.99), 1),
                )
            return result
        elapsed = state["t1"] - state["t0"]
        rtts_us.sort()
        result.update(
            status="ok",
            seconds=round(elapsed, 4),
            round_trips_per_s=round(count / elapsed, 1),
            p50_us=round(_percentile(rtts_us, 0.50), 1),
            p99_us=round(_percentile(rtts_us, 0.99), 1),
            max_us=round(rtts_us[-1], 1),
            ping_cpu_us_per_rt=round((state["cpu1"] - state["cpu0"]) / count * 1e6, 1),
            lost=state["lost"],
        )
        return result
    except (KeyboardInterrupt, ExternalShutdownException):
        result["status"] = "interrupted"
        return result
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    """``python -m cndsc_bench.pingpong_node {ping,echo}``: one side of the ping-pong."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("side", choices=("ping", "echo"))
    parser.add_argument("--variant", choices=VARIANTS, required=True)
    parser.add_argument("--qos", default=QOS_CHOICES[0])
    parser.add_argument("--count", type=int, default=5000)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--echo-variant", choices=VARIANTS)
    args = parser.parse_args(argv)
    reliability, depth = parse_qos(args.qos)
    if args.side == "echo":
        return _echo_main(args.variant, reliability, depth)
    result = _ping_main(args.variant, args.count, args.warmup, reliability, depth,
                        args.timeout, args.echo_variant or args.variant)
    status(protocol.Pingpong(result=result))
    # Leave without waiting on executor threads that may be stuck in C++.
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
