"""An e-stop reset and an enable queued together at the actuator: the reset is taken first.

``tankcar estop --reset --enable`` publishes the reset, waits until the
actuator's reader has acknowledged it, then publishes the enable. A busy
actuator can then find both queued at one wake-up; the executor takes ready
subscriptions in creation order, so the actuator must take the reset first,
or the enable is refused as "enable while latched" and the jacks stay off.

This script latches an e-stop on the project's actuator node, queues a reset
and an enable while the node does not spin (both acknowledged by its reader),
then spins it and prints ``enabled <bool> latched <bool>``. Exit 0 when done.
"""
from __future__ import annotations

import time

from tankcar_ros.process import apply_discovery_default

apply_discovery_default()

import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Bool, Empty  # noqa: E402

from tankcar_ros.executor import LeanExecutor  # noqa: E402
from tankcar_sim.nodes.actuator import make_actuator_node  # noqa: E402


def _spin_until(executor: LeanExecutor, done, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(0.05)
    return True


def main() -> int:
    rclpy.init(args=['--ros-args', '-p', 'wait_subscribers:=0', '-p', 'startup_timeout:=0.1'])
    actuator = make_actuator_node()
    operator = rclpy.create_node('estop_order_operator')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    enable = operator.create_publisher(Bool, '/tankcar/enable', qos)
    reset = operator.create_publisher(Empty, '/tankcar/estop_reset', qos)
    executor = LeanExecutor()
    executor.add_node(actuator)
    deadline = time.monotonic() + 30.0
    while enable.get_subscription_count() < 1 or reset.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            print('no match')
            return 1
        time.sleep(0.01)
    enable.publish(Bool(data=False))
    enable.wait_for_all_acked(Duration(seconds=30))
    if not _spin_until(executor, lambda: not actuator.core.enabled, 30.0):
        print('e-stop not taken')
        return 1
    # the order of `tankcar estop --reset --enable`, each acknowledged before the next;
    # the actuator does not spin meanwhile, so both wait in its readers
    reset.publish(Empty())
    acked_reset = reset.wait_for_all_acked(Duration(seconds=30))
    enable.publish(Bool(data=True))
    acked_enable = enable.wait_for_all_acked(Duration(seconds=30))
    print(f'acked {acked_reset} {acked_enable}', flush=True)
    _spin_until(executor, lambda: actuator.counts['received']['enable'] >= 2
                and actuator.counts['received']['reset'] >= 1, 30.0)
    for _ in range(5):
        executor.spin_once(0.02)
    print(f'enabled {actuator.core.enabled} latched {actuator.core.latched}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
