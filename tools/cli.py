"""`forcefield <command>`: one entry point for every service and tool."""

from __future__ import annotations

import importlib
import sys

from shared.schema import did_you_mean

# command -> (module with main(argv) -> int, one line of help)
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("services.router.__main__", "the Zenoh router every service connects to"),
    "sim": ("services.sim.__main__", "the 2.5D sim world: physics, depth camera, LIDAR, events"),
    "joystick": (
        "services.joystick.__main__",
        "joystick gateway: serial bridge, js device, keyboard, virtual driver, replay",
    ),
    "perception": ("services.perception.__main__", "depth + LIDAR -> layered polar ranges"),
    "arbiter": (
        "services.arbiter.__main__",
        "the DLAFF arbiter: joystick + layers -> damped wheel demands",
    ),
    "motor": (
        "services.motor.__main__",
        "motor driver: ramps, watchdog, to the sim or serial bridge",
    ),
    "bridge": (
        "services.bridge.__main__",
        "one serial port of the bridge module served as a joystick and a motor link",
    ),
    "record": ("services.record.__main__", "record the whole bus to MCAP"),
    "replay": ("services.replay.__main__", "publish a recording back onto the bus"),
    "view": ("services.view.__main__", "Rerun view of the stack (live or to an .rrd file)"),
    "sensors": (
        "services.sensors.__main__",
        "real sensors (LIDAR, depth camera) instead of the sim",
    ),
    "ros2": (
        "services.ros2.__main__",
        "ROS 2 bridge: the bus on ROS 2, ROS 2 sensors in, a cmd_vel collision monitor",
    ),
    "trial": ("tools.trial", "runs of one scenario, driver and assistance mode"),
    "evaluate": ("tools.evaluate", "the paper's protocol (Table I), all modes"),
    "sweep": ("tools.sweep", "a grid of chair or arbiter tunings, each a full evaluation"),
    "bench": ("tools.bench", "benchmarks as JSON (--scaling: cost curves and a plot)"),
    "coverage": ("tools.coverage", "where the sensors see, per layer, with the chair in the way"),
    "status": ("tools.status", "live services, topic rates and ages, error counters"),
    "params": ("tools.params", "read or set a running service's parameters"),
    "up": ("tools.up", "launch the whole stack (what `make up` runs)"),
    "schema": ("tools.schemas", "JSON Schemas of scenarios and profiles, for editors"),
    "credentials": (
        "tools.credentials",
        "fresh secrets (and TLS certificates) for the secure two-host deploy",
    ),
}


def services() -> list[str]:
    """The commands that are services of the stack (the rest are tools)."""
    return [c for c, (module, _) in COMMANDS.items() if module.startswith("services.")]


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("forcefield")
    except PackageNotFoundError:  # a checkout that was not installed
        return "unknown (not installed)"


def usage() -> str:
    width = max(len(c) for c in COMMANDS)
    lines = [
        "usage: forcefield <command> [options]   (forcefield <command> --help)",
        "       forcefield --version",
        "",
        "Collision avoidance for powered wheelchairs (3D DLAFF), as services on a Zenoh bus.",
        "",
        "services (each its own process; `forcefield up` starts a whole stack):",
    ]
    lines += [f"  {c:<{width}}  {h}" for c, (_, h) in COMMANDS.items() if c in services()]
    lines += ["", "tools:"]
    lines += [f"  {c:<{width}}  {h}" for c, (_, h) in COMMANDS.items() if c not in services()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    if argv[0] in ("-V", "--version", "version"):
        print(f"forcefield {version()}")
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(
            f"forcefield: unknown command {cmd!r}{did_you_mean(cmd, COMMANDS)}\n\n{usage()}",
            file=sys.stderr,
        )
        return 2
    module_name = COMMANDS[cmd][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(f"forcefield {cmd}: not implemented yet", file=sys.stderr)
            return 3
        raise
    import zenoh

    from shared.bus import zenoh_error_text

    try:
        return int(module.main(rest) or 0)
    except zenoh.ZError as exc:  # a library's message, without its source paths
        print(f"forcefield {cmd}: zenoh: {zenoh_error_text(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
