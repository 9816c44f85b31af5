"""The rclpy side of the bridge: the ROS 2 environment, a context, a node and the thread
that spins it. rclpy is imported only in here, and only when a `RosNode` is made, so the
rest of the project never needs the ROS 2 extra (`missing()` says how to install it).

ROS 2 in a plain virtual environment: the wheels bring Fast DDS (rmw_fastrtps_cpp) and
set their library path themselves. What a node needs from the environment is set here
before rclpy starts: the rmw (Fast DDS unless RMW_IMPLEMENTATION says otherwise), the
domain (ROS_DOMAIN_ID) and how far discovery reaches (ROS_AUTOMATIC_DISCOVERY_RANGE,
LOCALHOST by default: like the rest of the stack, loopback only unless asked).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import threading
from collections.abc import Callable
from typing import Any

INSTALL_HINT = "pip install -e '.[ros2]' (or make setup-ros2; docs/ros2.md)"
DISCOVERY = {
    "localhost": "LOCALHOST",
    "subnet": "SUBNET",
    "off": "OFF",
    "system_default": "SYSTEM_DEFAULT",
}
DEFAULT_RMW = "rmw_fastrtps_cpp"


def missing() -> str | None:
    """Why ROS 2 cannot be used here (with the way to install it), or None when it can."""
    try:
        importlib.import_module("rclpy")
    except ImportError as exc:
        return f"ROS 2 (rclpy) is not installed ({exc}): {INSTALL_HINT}"
    return None


def ros_environment(domain_id: int | None, discovery: str) -> None:
    """Set what the rmw reads when rclpy starts: rmw, domain and discovery range."""
    os.environ.setdefault("RMW_IMPLEMENTATION", DEFAULT_RMW)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY[discovery]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; it would override the range
    if domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)


def message_class(typename: str) -> type:
    """'sensor_msgs/msg/LaserScan' -> rclpy's generated class."""
    pkg, kind, name = typename.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RosNode:
    """One rclpy context with one node, spun by a single-threaded executor on its own
    thread: every subscription and timer callback runs there, one at a time."""

    def __init__(self, name: str, namespace: str, domain_id: int | None, discovery: str) -> None:
        ros_environment(domain_id, discovery)
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from rclpy.signals import SignalHandlerOptions

        self.rmw = rclpy.get_rmw_implementation_identifier()
        self.context = rclpy.Context()
        rclpy.init(
            args=["--ros-args", "--disable-external-lib-logs"],
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,  # the service's own handlers stay
        )
        try:
            self.node = rclpy.create_node(
                name,
                namespace=namespace,
                context=self.context,
                start_parameter_services=False,
                enable_rosout=False,
            )
        except BaseException:
            self.context.try_shutdown()
            raise
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.out_qos = QoSProfile(depth=5)  # reliable: RViz's default subscriptions match it
        self.in_qos = qos_profile_sensor_data  # best effort: matches every publisher
        self._thread = threading.Thread(target=self._spin, name=f"ros2-{name}", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException, ShutdownException

        try:
            self.executor.spin()
        except (ExternalShutdownException, ShutdownException):
            pass
        except BaseException as exc:  # noqa: BLE001 - reported by the service thread
            self.error = exc

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def publisher(self, typename: str, topic: str, qos: Any = None) -> Any:
        return self.node.create_publisher(
            message_class(typename), topic, qos if qos is not None else self.out_qos
        )

    def subscribe_raw(
        self, typename: str, topic: str, callback: Callable[[bytes], None], qos: Any = None
    ) -> Any:
        """Serialized CDR bytes of every message on `topic`, on the executor's thread."""
        return self.node.create_subscription(
            message_class(typename),
            topic,
            callback,
            qos if qos is not None else self.in_qos,
            raw=True,
        )

    def subscribe(
        self, typename: str, topic: str, callback: Callable[[Any], None], qos: Any = None
    ) -> Any:
        return self.node.create_subscription(
            message_class(typename), topic, callback, qos if qos is not None else self.in_qos
        )

    def timer(self, period_s: float, callback: Callable[[], None]) -> Any:
        return self.node.create_timer(period_s, callback)

    def resolve(self, topic: str) -> str:
        """The fully qualified name of `topic` in this node's namespace."""
        return self.node.resolve_topic_name(topic)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.shutdown(timeout_sec=2.0)
        with contextlib.suppress(Exception):
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self.context.try_shutdown()
        self._thread.join(2.0)

    def __enter__(self) -> RosNode:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
