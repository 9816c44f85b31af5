"""`forcefield bench` ros2 section: cmd_vel on ROS 2 to cmd_vel_safe on ROS 2.

A ROS 2 node in this process publishes geometry_msgs/Twist on cmd_vel, one sample at a
time with a speed distinct from the last; `forcefield ros2` makes it the joystick, the
arbiter (mode none, so the command is the demand) answers with arbiter/command, and the
bridge publishes it on cmd_vel_safe, where the node times the first reply that carries
the speed it sent. Real processes: the router, the arbiter and the bridge; Fast DDS
(loopback discovery, a domain of this run's own) on either side, Zenoh between.
"""

from __future__ import annotations

import os
import time
from typing import Any

from services.ros2 import rosnode
from services.ros2.core import TWIST, from_cdr, to_cdr, twist_msg
from shared.config import load_chair
from tools.bench import RoundTrips, _speed, percentiles
from tools.common import Procs, free_port, open_client, wait_alive


def bench_ros2(n: int = 400) -> dict[str, Any]:
    why = rosnode.missing()
    if why:
        return {"ros2_skipped": why}
    chair = load_chair()
    chair_id = f"benchros2x{os.getpid()}"
    domain = 101 + os.getpid() % 100
    cmd_vel, safe = f"/{chair_id}/cmd_vel", f"/{chair_id}/cmd_vel_safe"
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def speed(i: int) -> float:
        return _speed(i) * chair.drive.max_speed

    def matches(data: bytes, i: int) -> bool:
        try:
            v = from_cdr(data, TWIST).linear.x
        except Exception:  # noqa: BLE001 - a reply that is no Twist is no match
            return False
        return abs(v - speed(i)) < 1e-4

    with Procs(chair_id, endpoint) as procs:
        procs.service("router")
        procs.service("arbiter", "--set", "mode=none")
        procs.service(
            "ros2", "--set", f"domain_id={domain}", "--set", "to_ros=none",
            "--set", f"cmd_vel={cmd_vel}", "--set", f"cmd_vel_safe={safe}",
        )  # fmt: skip
        with open_client(endpoint) as s:
            wait_alive(s, chair_id, {"arbiter", "ros2"})
        trips = RoundTrips(matches)
        with rosnode.RosNode(f"bench_{os.getpid()}", "/", domain, "localhost") as node:
            pub = node.publisher(TWIST, cmd_vel)
            node.subscribe_raw(TWIST, safe, trips.on_reply, node.out_qos)
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not (
                pub.get_subscription_count() and node.node.count_publishers(safe)
            ):
                time.sleep(0.05)
            time.sleep(0.5)
            lat = trips.run(
                lambda i: to_cdr(twist_msg(speed(i), 0.0)),
                lambda i, payload: pub.publish(payload),
                n,
                0.02,
            )
    return {**percentiles("ros2", lat), "ros2_rmw": node.rmw}
