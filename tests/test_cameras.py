"""Several depth cameras as real processes: perception waits for every camera of the
profile and fuses them all; the sim publishes each on its own topics (deploy/chairs/
wide-view.yaml: head on sensors/depth, left and right on sensors/depth/<name>)."""

from __future__ import annotations

import queue
import time

from services.sim.raycast import sensor_rig
from shared import messages
from shared.config import DEPLOY_DIR, load_chair
from shared.messages import Envelope
from tests.procs import Stack
from tests.samples import POSE, box_room

WIDE = DEPLOY_DIR / "chairs" / "wide-view.yaml"


def test_perception_waits_for_every_camera_then_the_sim_feeds_them_all(stack: Stack) -> None:
    chair = load_chair(WIDE)
    stack.start("router")
    stack.start("perception", "--chair", str(WIDE))
    stack.wait_alive("perception")
    got: queue.Queue = queue.Queue()
    stack.client().declare_subscriber(
        stack.key("perception/layers"),
        lambda s: got.put(messages.decode("perception/layers", s.payload.to_bytes())),
    )
    rig = sensor_rig(box_room(), chair, scale=0.25)
    frames = [r.depth_mm(POSE) for r in rig]
    scan = rig[0].scan(POSE)
    a0, inc, _ = rig[0].scan_angles()
    lc = chair.lidar
    seq = [0]

    def put(topic: str, msg: object) -> None:
        seq[0] += 1
        stack.client().put(
            stack.key(topic),
            messages.encode(topic, msg),
            attachment=Envelope(seq[0], time.time_ns(), b"test-cameras-000").pack(),
        )

    def publish(cameras: range) -> int:
        t = time.time_ns()
        put("sensors/scan", messages.scan_msg(t, scan, a0, inc, lc.range_min, lc.range_max, 0.05))
        for i in cameras:
            cam = rig[i].camera
            image, info = messages.depth_topics(i, cam.name)
            put(image, messages.depth_image_msg(t, frames[i], f"{cam.name}_optical"))
            put(
                info,
                messages.camera_info_msg(t, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
            )
        return t

    time.sleep(0.3)
    for _ in range(10):  # two of the three cameras for half a second: nothing comes out
        publish(range(2))
        time.sleep(0.05)
    assert got.empty()
    deadline = time.monotonic() + 10.0
    while got.empty():
        assert time.monotonic() < deadline, stack.log("perception")
        oldest = publish(range(3))
        time.sleep(0.05)
    out = got.get()
    assert messages.stamp_ns(out) <= oldest  # stamped with the oldest input in it
    layers = messages.layered_ranges(out)
    assert [lr.name for lr in layers.layers] == ["legs", "body", "head", "scan"]
    body = layers.layer("body")
    assert body.seen_from is not None and len(body.seen_from) == 180
    # the east wall 2 m ahead, seen by the head camera over the user's head
    ahead = int((0.0 - layers.angle_min) / layers.angle_increment)
    assert abs(float(body.ranges[ahead]) - 2.0) < 0.05

    # the sim with the same profile publishes every camera on its own topics
    frame_ids: dict[str, set[str]] = {}

    def on_image(topic: str):  # noqa: ANN202
        def cb(s: object) -> None:
            msg = messages.decode(topic, s.payload.to_bytes())  # type: ignore[attr-defined]
            frame_ids.setdefault(topic, set()).add(msg.header.frame_id)

        return cb

    topics = [messages.depth_topics(i, c.name)[0] for i, c in enumerate(chair.cameras)]
    for t in topics:
        stack.client().declare_subscriber(stack.key(t), on_image(t))
    stack.start("sim", "--chair", str(WIDE), "--set", "depth_scale=0.25")
    deadline = time.monotonic() + 15.0
    while set(frame_ids) != set(topics):
        assert time.monotonic() < deadline, (frame_ids, stack.log("sim"))
        time.sleep(0.05)
    assert frame_ids == {
        "sensors/depth": {"head_optical"},
        "sensors/depth/left": {"left_optical"},
        "sensors/depth/right": {"right_optical"},
    }
    since = time.time_ns()  # perception goes on, now from the sim's cameras
    fresh = got.get(timeout=5.0)
    while messages.stamp_ns(fresh) < since:
        fresh = got.get(timeout=5.0)
