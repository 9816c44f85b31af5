"""The identity table (tools/identities.py) says what the safety contract asks for.

Only the arbiter may command the motor driver and only the motor driver the drive; on a
real chair nothing that may connect from off the chair may put sensor data or drive; remote
driving is off until enabled; every service of the stacks that run secured has an identity
entitled to its own keys and to nothing else's; docs/safety.md shows the table as it is.
"""

from __future__ import annotations

import re

from shared import messages
from shared.config import REPO_ROOT
from tools import identities as ids
from tools.up import load_stack


def _puts(profile: str, topic: str) -> set[str]:
    def covers(pattern: str) -> bool:
        return pattern == topic or (
            pattern.endswith("/**") and topic.startswith(pattern[:-2].rstrip("/") + "/")
        )

    return {i.name for i in ids.in_profile(profile) if any(covers(p) for p in i.puts)}


def test_only_the_arbiter_commands_the_motor_and_only_the_motor_the_drive() -> None:
    for profile in ids.PROFILES:
        assert _puts(profile, "arbiter/command") == {"arbiter"}
        assert _puts(profile, "motor/command") == {"motor"}
        assert ids.identity("arbiter").local and ids.identity("motor").local


def test_on_a_real_chair_only_chair_local_identities_put_sensor_data_or_drive() -> None:
    for topic in ("sensors/depth", "sensors/camera_info", "sensors/scan", "perception/layers"):
        who = _puts("chair", topic)
        assert who and all(ids.identity(n).local for n in who), (topic, who)
    assert "sim" not in {i.name for i in ids.in_profile("chair")}
    assert "sim" in _puts("dev", "sensors/scan")  # the development split's laptop
    remote_drivers = {n for n in _puts("chair", "joystick") if not ids.identity(n).local}
    assert remote_drivers == {"remote-driver"}
    assert not ids.identity("remote-driver").enabled  # credentials only when enabled
    users = (ids.SECURE_DIR / "users-chair.txt").read_text()
    assert "remote-driver" not in users and "sim" not in users


def test_every_topic_has_a_limit_and_every_put_is_a_topic() -> None:
    assert set(messages.MAX_PAYLOAD) == set(messages.TOPICS)
    for i in ids.IDENTITIES:
        for p in i.puts:
            base = p[:-3] if p.endswith("/**") else p
            assert any(t == base or t.startswith(base + "/") for t in messages.TOPICS), (i, p)


def test_the_services_of_every_secured_stack_have_their_own_identity() -> None:
    """Each entry runs with an identity that may declare that service's keys."""
    fields = ("scenario", "driver", "assist", "record", "view_flag", "file", "interactive")
    values = dict.fromkeys(fields, "x")
    secured = ("two-host-chair", "two-host-laptop", "secure-chair", "secure-laptop")
    for stack in (*secured, "two-host-chair-tls", "two-host-laptop-tls"):
        for spec in load_stack(stack, values):
            zen = next(a for a in spec.args if a.startswith("deploy/zenoh/secure"))
            name = zen.rsplit("/", 1)[-1].removesuffix(".json5")
            if spec.name == "router":
                assert name == f"router-{'dev' if stack.startswith('two-host') else 'chair'}"
                continue
            assert spec.name in ids.identity(name).services, (stack, spec.name, name)
            profile = "dev" if stack.startswith("two-host") else "chair"
            assert profile in ids.identity(name).profiles, (stack, name)
    laptop = (REPO_ROOT / "deploy" / "stacks" / "two-host-laptop.yaml").read_text()
    assert "monitor.json5" not in laptop  # the laptop carries no parameter-setting identity


def test_docs_show_the_identity_table_as_it_is() -> None:
    doc = (REPO_ROOT / "docs" / "safety.md").read_text()
    assert ids.markdown_table() in doc, "docs/safety.md: paste tools.identities.markdown_table()"
    for i in ids.IDENTITIES:
        assert re.search(rf"`{re.escape(i.name)}`", doc)
