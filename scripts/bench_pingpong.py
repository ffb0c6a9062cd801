#!/usr/bin/env python3
"""Raw rclpy ping-pong benchmark between two processes.

The ping side (this process, or a fresh child of the caller when run through
``run_pingpong``) publishes ``sensor_msgs/msg/JointState`` (3 values) on
``/bench/ping``; an echo process, started as a child via ``sys.executable``,
republishes every message it receives on ``/bench/pong`` from inside its
subscription callback. The ping side publishes the next ping from inside its
pong callback, so one round trip is in flight at a time.

Each measurement runs in its own process tree with a hard timeout, so an
executor that never delivers (or ignores SIGTERM) is reported as ``hangs``
instead of stalling the caller.

Usage::

    python scripts/bench_pingpong.py                 # all variants, table
    python scripts/bench_pingpong.py --json          # machine-readable
    python scripts/bench_pingpong.py --variant events --qos best_effort:10

Importing this module has no side effects; ``run_pingpong`` is the API.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

VARIANTS = ("single", "events", "multi", "events_spin")
# "events_spin" is EventsExecutor driven by plain spin() (no timeout): it shows the
# rclpy 7.1.x bug that _spin() works around, and exercises the hang detection.
DEFAULT_VARIANTS = ("single", "events", "multi")
QOS_CHOICES = ("reliable:10", "reliable:1", "best_effort:10")
PING_TOPIC = "/bench/ping"
PONG_TOPIC = "/bench/pong"
RESULT_PREFIX = "PINGPONG_RESULT "
# A ping is given up on (and a fresh one sent) after this long without its pong.
RESEND_AFTER_S = 0.25
MATCH_TIMEOUT_S = 15.0
# Fast DDS derives UDP ports from the domain id; above 232 the participant fails to
# start (rcl init error, exit code 1).
MAX_DOMAIN_ID = 232


def _parse_qos(qos: str) -> tuple[str, int]:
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


def _watch_parent(parent_pid: int, deadline_s: float) -> None:
    """Exit hard if the parent goes away or the deadline passes (echo side)."""

    def watch() -> None:
        end = time.monotonic() + deadline_s
        while True:
            if os.getppid() != parent_pid or time.monotonic() > end:
                os._exit(3)
            time.sleep(0.2)

    threading.Thread(target=watch, daemon=True).start()


def _spin(executor, variant: str) -> None:
    """Spin until shutdown.

    EventsExecutor in rclpy 7.1.x runs no callbacks at all (and busy-loops a core, and
    does not react to SIGINT) when waiting without a timeout: ``spin()``,
    ``spin_once()`` and ``spin_until_future_complete(f)`` all fail that way. Any
    finite timeout works, so spin it in bounded slices.
    """
    if variant != "events":
        executor.spin()
        return
    import rclpy
    from rclpy.task import Future

    never = Future()
    while rclpy.ok():
        executor.spin_until_future_complete(never, timeout_sec=1.0)


# --------------------------------------------------------------------------- echo side


def _echo_main(variant: str, reliability: str, depth: int, deadline_s: float) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    _watch_parent(os.getppid(), deadline_s)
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
    """Run the ping side in this process; start the echo side as a child."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    echo = subprocess.Popen(
        [
            sys.executable,
            os.path.abspath(__file__),
            "--_echo",
            "--variant",
            echo_variant,
            "--qos",
            f"{reliability}:{depth}",
            "--timeout",
            str(timeout_s + MATCH_TIMEOUT_S + 10.0),
        ],
        env=os.environ.copy(),
    )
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
        if time.perf_counter_ns() - state["sent_ns"] > RESEND_AFTER_S * 1e9:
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
        _stop_child(echo)


def _stop_child(proc: subprocess.Popen, grace_s: float = 3.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL one child we started, by its PID."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
            return
        except subprocess.TimeoutExpired:
            continue


# --------------------------------------------------------------------------- public API


def run_pingpong(
    variant: str,
    count: int = 5000,
    domain_id: int = 200,
    *,
    reliability: str = "reliable",
    depth: int = 10,
    warmup: int = 500,
    timeout_s: float | None = None,
    echo_variant: str | None = None,
) -> dict:
    """Measure ``count`` round trips for one executor variant; return a result dict.

    The measurement runs in a fresh child process (which starts the echo side as
    its own child) with ``ROS_DOMAIN_ID=domain_id`` and localhost-only discovery.
    If it does not finish within ``timeout_s`` the tree is killed and
    ``status`` is ``"hangs"`` (no pong at all) or ``"slow"`` (some, with
    ``partial_*`` figures). On success ``status`` is ``"ok"`` and the dict has
    ``round_trips_per_s``, ``p50_us``, ``p99_us``, ``max_us``,
    ``ping_cpu_us_per_rt`` and ``lost``.
    """
    echo_variant = echo_variant or variant
    if variant not in VARIANTS or echo_variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}")
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"domain_id must be in 0..{MAX_DOMAIN_ID} (Fast DDS port range)")
    if timeout_s is None:
        # ~1 ms per round trip is already 3x slower than measured; allow slack.
        timeout_s = 20.0 + (count + warmup) * 0.002
    env = os.environ.copy()
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    cmd = [
        sys.executable,
        os.path.abspath(__file__),
        "--_ping",
        "--variant",
        variant,
        "--count",
        str(count),
        "--warmup",
        str(warmup),
        "--qos",
        f"{reliability}:{depth}",
        "--timeout",
        str(timeout_s),
        "--echo-variant",
        echo_variant,
    ]
    base = {
        "variant": variant,
        "echo_variant": echo_variant,
        "reliability": reliability,
        "depth": depth,
        "count": count,
        "warmup": warmup,
        "domain_id": domain_id,
    }
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    hard_limit = timeout_s + MATCH_TIMEOUT_S + 5.0
    try:
        out, err = proc.communicate(timeout=hard_limit)
    except subprocess.TimeoutExpired:
        # The ping process ignored its own timeout (executor stuck in C++).
        # Its echo child exits by itself once it sees its parent gone.
        _stop_child(proc, grace_s=2.0)
        proc.communicate()
        return {**base, "status": "hangs", "detail": f"no exit after {hard_limit:.0f} s"}
    for line in out.splitlines():
        if line.startswith(RESULT_PREFIX):
            result = json.loads(line[len(RESULT_PREFIX) :])
            if result.get("status") == "timeout":
                # "hangs": nothing delivered; "slow": delivers, but not `count` in time.
                got = result.get("received", 0)
                result["status"] = "slow" if got > 0 else "hangs"
                result["detail"] = (
                    f"{got} of {count + warmup} pongs in {timeout_s:.0f} s"
                    f" ({result.get('resent', 0)} pings re-sent after"
                    f" {RESEND_AFTER_S * 1000:.0f} ms silence)"
                )
                if "partial_round_trips_per_s" in result:
                    result["detail"] += (
                        f"; so far {result['partial_round_trips_per_s']:.0f} rt/s,"
                        f" p50 {result['partial_p50_us']:.0f} us,"
                        f" p99 {result['partial_p99_us']:.0f} us"
                    )
            return result
    tail = " | ".join((out + err).strip().splitlines()[-3:])
    return {
        **base,
        "status": "error",
        "detail": f"exit code {proc.returncode}, no result; stderr: {tail}",
    }


# --------------------------------------------------------------------------- CLI


def _format_table(results: list[dict]) -> str:
    header = (
        f"{'ping/echo':<13} {'qos':<15} {'status':<7} {'rt/s':>8} {'p50 us':>8} "
        f"{'p99 us':>8} {'max us':>9} {'cpu us/rt':>9} {'lost':>5}"
    )
    lines = [header, "-" * len(header)]
    for r in results:
        qos = f"{r['reliability']}:{r['depth']}"
        name = r["variant"]
        if r.get("echo_variant", name) != name:
            name = f"{name}/{r['echo_variant']}"
        if r.get("status") == "ok":
            lines.append(
                f"{name:<13} {qos:<15} {'ok':<7} {r['round_trips_per_s']:>8.0f} "
                f"{r['p50_us']:>8.0f} {r['p99_us']:>8.0f} {r['max_us']:>9.0f} "
                f"{r['ping_cpu_us_per_rt']:>9.0f} {r['lost']:>5}"
            )
        else:
            lines.append(f"{name:<13} {qos:<15} {r.get('status', '?'):<7} {r.get('detail', '')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variant", choices=VARIANTS, action="append")
    parser.add_argument("--qos", action="append", help=f"e.g. {', '.join(QOS_CHOICES)}")
    parser.add_argument("--count", type=int, default=5000)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--domain-id", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=None)
    parser.add_argument(
        "--echo-variant", choices=VARIANTS, help="executor of the echo side (default: same)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON results")
    parser.add_argument("--_echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--_ping", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    qos_list = args.qos or list(QOS_CHOICES)
    if args._echo:
        reliability, depth = _parse_qos(qos_list[0])
        return _echo_main(args.variant[0], reliability, depth, args.timeout or 120.0)
    if args._ping:
        reliability, depth = _parse_qos(qos_list[0])
        result = _ping_main(
            args.variant[0],
            args.count,
            args.warmup,
            reliability,
            depth,
            args.timeout,
            args.echo_variant or args.variant[0],
        )
        print(RESULT_PREFIX + json.dumps(result), flush=True)
        # Leave without waiting on executor threads that may be stuck in C++.
        sys.stdout.flush()
        os._exit(0)

    runs = [(v, q) for v in (args.variant or DEFAULT_VARIANTS) for q in qos_list]
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID + 1 - len(runs):
        parser.error(
            f"--domain-id: runs use ids {args.domain_id}..{args.domain_id + len(runs) - 1},"
            f" Fast DDS allows at most {MAX_DOMAIN_ID}"
        )
    results = []
    domain_id = args.domain_id
    for variant, qos in runs:
        reliability, depth = _parse_qos(qos)
        r = run_pingpong(
            variant,
            args.count,
            domain_id,
            reliability=reliability,
            depth=depth,
            warmup=args.warmup,
            timeout_s=args.timeout,
            echo_variant=args.echo_variant,
        )
        results.append(r)
        if not args.json:
            print(f"  {variant} {qos}: {r.get('status')}", file=sys.stderr, flush=True)
        domain_id += 1  # no crosstalk from a previous, possibly lingering, run
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(_format_table(results))
    return 0 if all(r.get("status") == "ok" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
