"""Test helper process: receive JointState messages and write them as JSON lines.

Prints ``ready`` once subscribed and ``received N`` at the end; exits 0 when
``--count`` messages arrived within ``--timeout`` s, else 1.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from tankcar_ros.process import TeardownDeadline, middleware_teardown


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('--topic', default='/tankcar/state')
    parser.add_argument('--count', type=int, required=True)
    parser.add_argument('--out', required=True, help='JSON-lines file of the received messages')
    parser.add_argument('--timeout', type=float, default=15.0)
    args = parser.parse_args()

    rclpy.init()
    node = Node('test_subscriber')
    received = []

    def on_message(msg: JointState) -> None:
        received.append({'name': list(msg.name), 'position': list(msg.position),
                         'velocity': list(msg.velocity),
                         'stamp': [msg.header.stamp.sec, msg.header.stamp.nanosec]})

    node.create_subscription(JointState, args.topic, on_message,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('ready', flush=True)
    deadline = time.monotonic() + args.timeout
    try:
        while len(received) < args.count and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        with open(args.out, 'w') as f:
            for item in received:
                f.write(json.dumps(item) + '\n')
        print(f'received {len(received)}', flush=True)
        code = 0 if len(received) >= args.count else 1
        with TeardownDeadline(code):  # as the nodes do: a hung teardown keeps the code
            middleware_teardown(node, executor)
    return code


if __name__ == '__main__':
    sys.exit(main())
