#!/usr/bin/env python3
"""The surface law as a standalone rclpy node: no import of cndsc, only the topic contract.

Subscribes /plant/state (x1..xn in position) and /reference (y_r in position, dy_r/dt in
velocity), and for every stamp t_k that has both publishes /control (effort [u], stamped t_k)
and /controller/diagnostics (e1..en, frame_id 'surface_law_node'). The law is the plugin's
(surface_law.py beside this file). Run it as the controller of a run:

    run_experiment.py --example 1 --duration 20 --out runs/ext \\
        --controller-command '.venv/bin/python examples/surface_law_node.py'

Parameters (--ros-args -p): rate [Hz] (default 1000), k, alpha (as the plugin's).
"""

import sys
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

sys.path.insert(0, str(Path(__file__).resolve().parent))
from surface_law import SurfaceLaw

#: The graph's QoS: reliable, volatile, deep enough never to drop a step.
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class SurfaceLawNode(Node):
    """Pairs state and reference by stamp, answers with the law's u."""

    def __init__(self):
        super().__init__('surface_law_node')
        rate = self.declare_parameter('rate', 1000.0).value
        self.k = list(self.declare_parameter('k', [20.0]).value)
        self.alpha = list(self.declare_parameter('alpha', [0.005]).value)
        self.dt = 1.0 / rate
        self.law = None
        self.states, self.references = {}, {}
        self.control = self.create_publisher(JointState, '/control', QOS)
        self.diagnostics = self.create_publisher(JointState, '/controller/diagnostics', QOS)
        self.create_subscription(JointState, '/plant/state', self.on_state, QOS)
        self.create_subscription(JointState, '/reference', self.on_reference, QOS)

    @staticmethod
    def stamp(message):
        return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec

    def on_state(self, message):
        self.states[self.stamp(message)] = (message.header.stamp, list(message.position))
        self.answer(self.stamp(message))

    def on_reference(self, message):
        self.references[self.stamp(message)] = (message.position[0], message.velocity[0])
        self.answer(self.stamp(message))

    def answer(self, ns):
        if ns not in self.states or ns not in self.references:
            return
        for old in [k for k in self.states if k < ns]:  # real time: a newer state wins
            del self.states[old]
        for old in [k for k in self.references if k < ns]:
            del self.references[old]
        stamp, x = self.states.pop(ns)
        y_r, dy_r = self.references.pop(ns)
        if self.law is None:
            self.law = SurfaceLaw(len(x), k=self.k, alpha=self.alpha)
        # t_k = k · dt, as the plant computes it
        u, diagnostics = self.law.step(ns // round(self.dt * 1e9) * self.dt, x, y_r, dy_r,
                                       self.dt)
        control = JointState(name=['u'], effort=[float(u)])
        control.header.stamp = stamp
        self.control.publish(control)
        report = JointState(name=list(diagnostics), position=[float(v) for v in
                                                              diagnostics.values()])
        report.header.stamp = stamp
        report.header.frame_id = 'surface_law_node'
        self.diagnostics.publish(report)


def main():
    rclpy.init()
    node = SurfaceLawNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
