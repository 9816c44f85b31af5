"""`forcefield coverage`: where a chair's sensors see, layer by layer, with the chair in the way.

For each layer of the chair profile, how many degrees of bearing around f1 are observed
at 0.3, 0.6, 1.0 and 2.0 m: a bearing counts when some sensor would measure an obstacle
there at some height in the layer's band (shared/visibility.py: a depth camera's
frustum and range, the LIDAR's plane, fov and range, and nothing of the chair itself,
its user and its camera masts, on the line of sight). It is how an owner chooses where
to mount cameras. Beside it, the same with the chair transparent: what the chair costs.

Human text (the table) goes to stderr; `--json` puts one object on stdout:
`{"chair": ..., "radii_m": [...], "layers": {"legs": {"0.3": degrees, ...}, ...},
"without_chair": {...}, "occluded": {...}, "inside_chair": {...}, "cameras": [...]}`.
`--report DIR` writes coverage.json, coverage.md and a top-view PNG per layer
(observed, occluded by the chair, outside every sensor).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from shared.config import ChairProfile, ConfigError, LayerProfile, load_chair
from shared.geometry import points_in_polygon
from shared.visibility import OCCLUDED, SEEN, Sight
from tools.common import save_figure

RADII = (0.3, 0.6, 1.0, 2.0)  # m from f1
STEP_DEG = 1.0  # bearing step of the table
Z_SAMPLES = 7  # heights per layer band
INSIDE = -1  # a point inside the layer's own footprint (the chair is there)
PLOT_RADIUS = 3.0  # m, the pictures' reach
PLOT_STEP_M = 0.02


def layer_heights(chair: ChairProfile, lp: LayerProfile) -> np.ndarray:
    """The heights at which a layer's band is looked for: Z_SAMPLES from the floor clearance
    (lower, perception calls it floor) to just under its top, and the LIDAR's plane."""
    lo = max(lp.z_min, chair.perception.floor_clearance)
    zs = list(np.linspace(lo, lp.z_max - 1e-3, Z_SAMPLES))
    lz = float(chair.lidar.mount.xyz[2])
    if lp.z_min <= lz < lp.z_max:
        zs.append(lz)
    return np.asarray(zs)


def classify_polar(
    chair: ChairProfile, sight: Sight, lp: LayerProfile, radii: np.ndarray, bearings: np.ndarray
) -> np.ndarray:
    """(radii, bearings) classes: SEEN, OCCLUDED (by the chair), OUTSIDE or INSIDE."""
    rr, tt = np.meshgrid(radii, bearings, indexing="ij")
    xy = np.stack([rr.ravel() * np.cos(tt.ravel()), rr.ravel() * np.sin(tt.ravel())], axis=1)
    zs = layer_heights(chair, lp)
    pts = np.concatenate([np.column_stack([xy, np.full(len(xy), z)]) for z in zs])
    cls = sight.classify(pts).reshape(len(zs), -1).max(axis=0)
    inside = np.zeros(len(xy), dtype=bool)
    for poly in lp.footprint:
        inside |= points_in_polygon(xy, np.asarray(poly))
    return np.where(inside, INSIDE, cls).reshape(rr.shape)


def camera_self_view(chair: ChairProfile) -> list[dict[str, Any]]:
    """Per depth camera, how much of its image the chair fills (rendered as the sim does)."""
    from services.sim.raycast import Raycaster
    from shared.scenario import parse_scenario

    empty = parse_scenario(
        {
            "world": {"size": [40.0, 40.0], "walls": False},
            "start": [20.0, 0.0, 0.0],
            "route": [[20.0, 0.0], [21.0, 0.0]],
            "goal": {"center": [21.0, 0.0], "radius": 0.3},
        },
        "<coverage>",
    )
    out = []
    for cam in chair.cameras:
        inv = Raycaster(empty, chair, camera=cam, scale=0.25).self_inverse_depth
        on = np.zeros(1) if inv is None else inv > 0.0
        near = np.zeros(1) if inv is None else inv > 1.0 / cam.range_min
        out.append(
            {
                "name": cam.name,
                "pixels_on_chair": round(float(on.mean()), 4),
                "pixels_nearer_than_range_min": round(float(near.mean()), 4),
            }
        )
    return out


def coverage(chair: ChairProfile) -> dict[str, Any]:
    """The coverage table of a chair as a JSON-ready object."""
    bearings = np.radians(np.arange(-180.0, 180.0, STEP_DEG) + STEP_DEG / 2.0)
    radii = np.asarray(RADII)
    sight, bare = Sight(chair), Sight(chair, chair_occludes=False)
    res: dict[str, Any] = {
        "chair": chair.name,
        "source": chair.source,
        "radii_m": list(RADII),
        "step_deg": STEP_DEG,
        "layers": {},
        "without_chair": {},
        "occluded": {},
        "inside_chair": {},
        "bands": {},
    }
    for lp in chair.layers:
        cls = classify_polar(chair, sight, lp, radii, bearings)
        free = classify_polar(chair, bare, lp, radii, bearings)

        def deg(c: np.ndarray, what: int) -> dict[str, float]:
            return {
                f"{r:.1f}": round(float((c[i] == what).sum() * STEP_DEG), 1)
                for i, r in enumerate(RADII)
            }

        res["layers"][lp.name] = deg(cls, SEEN)
        res["without_chair"][lp.name] = deg(free, SEEN)
        res["occluded"][lp.name] = deg(cls, OCCLUDED)
        res["inside_chair"][lp.name] = deg(cls, INSIDE)
        res["bands"][lp.name] = [lp.z_min, lp.z_max]
    res["cameras"] = camera_self_view(chair)
    return res


def table(res: dict[str, Any]) -> str:
    head = ["layer", "band (m)"] + [f"{r:g} m" for r in res["radii_m"]]
    rows = [head]
    for name, by_r in res["layers"].items():
        z0, z1 = res["bands"][name]
        bare = res["without_chair"][name]
        rows.append([name, f"{z0:.2f}-{z1:.2f}"] + [f"{by_r[k]:.0f} ({bare[k]:.0f})" for k in by_r])
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join(lines)


def markdown(res: dict[str, Any]) -> str:
    head = ["layer", "band (m)"] + [f"{r:g} m" for r in res["radii_m"]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, by_r in res["layers"].items():
        z0, z1 = res["bands"][name]
        bare = res["without_chair"][name]
        cells = [name, f"{z0:.2f}-{z1:.2f}"] + [f"{by_r[k]:.0f} ({bare[k]:.0f})" for k in by_r]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_layer(
    chair: ChairProfile, sight: Sight, lp: LayerProfile, res: dict[str, Any], path: Path
) -> None:
    """A top view of one layer: observed, occluded by the chair, outside every sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    n_r = int(round(PLOT_RADIUS / PLOT_STEP_M))
    r_edges = np.linspace(0.0, PLOT_RADIUS, n_r + 1)
    t_edges = np.radians(np.arange(-180.0, 180.0 + 1e-9, 1.0))
    r_mid = (r_edges[:-1] + r_edges[1:]) / 2.0
    t_mid = (t_edges[:-1] + t_edges[1:]) / 2.0
    cls = classify_polar(chair, sight, lp, r_mid, t_mid)
    rr, tt = np.meshgrid(r_edges, t_edges, indexing="ij")
    # forward up, left to the left: plot x = -y_body, plot y = x_body
    px, py = -rr * np.sin(tt), rr * np.cos(tt)
    colours = ["#ffffff", "#bdbdbd", "#f28e2b", "#59a14f"]  # inside, outside, occluded, seen
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    ax.pcolormesh(
        px, py, cls + 1, cmap=ListedColormap(colours), vmin=-0.5, vmax=3.5, shading="flat"
    )
    for poly in lp.footprint:
        p = np.asarray(poly + (poly[0],))
        ax.plot(-p[:, 1], p[:, 0], color="black", lw=1.2)
    for r in RADII:
        th = np.linspace(0, 2 * math.pi, 200)
        ax.plot(r * np.cos(th), r * np.sin(th), color="black", lw=0.5, ls="--")
        ax.text(0.0, r + 0.03, f"{r:g} m", fontsize=7, ha="center")
    for s in sight.sensors:
        ox, oy = s.origin[0], s.origin[1]
        fwd = s.rot[:, 0]
        ax.plot(-oy, ox, marker="o", color="navy", ms=4)
        ax.annotate(
            "",
            xy=(-oy - 0.35 * fwd[1], ox + 0.35 * fwd[0]),
            xytext=(-oy, ox),
            arrowprops={"arrowstyle": "->", "color": "navy", "lw": 1.0},
        )
        ax.text(-oy + 0.05, ox - 0.12, s.name, fontsize=7, color="navy")
    seen = res["layers"][lp.name]
    ax.set_title(
        f"{chair.name}: {lp.name} layer, z {lp.z_min:.2f}-{lp.z_max:.2f} m\n"
        "degrees observed at " + ", ".join(f"{k} m: {v:.0f}" for k, v in seen.items()),
        fontsize=9,
    )
    ax.set_xlabel("right of f1 (m)")
    ax.set_ylabel("ahead of f1 (m)")
    ax.set_aspect("equal")
    ax.set_xlim(-PLOT_RADIUS, PLOT_RADIUS)
    ax.set_ylim(-PLOT_RADIUS, PLOT_RADIUS)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(
        handles=[
            Patch(color=colours[3], label="observed"),
            Patch(color=colours[2], label="occluded by the chair"),
            Patch(color=colours[1], label="outside every sensor"),
            Patch(facecolor="white", edgecolor="black", label="the chair (this layer)"),
        ],
        loc="lower left",
        fontsize=7,
        framealpha=0.9,
    )
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="forcefield coverage",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--chair", help="chair profile (default deploy/chairs/default.yaml)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--report", type=Path, help="folder for coverage.json, .md and PNGs")
    args = p.parse_args(argv)
    try:
        chair = load_chair(args.chair)
    except ConfigError as exc:
        print(f"forcefield coverage: {exc}", file=sys.stderr)
        return 2
    res = coverage(chair)
    print(
        f"{chair.name} ({chair.source}): degrees of bearing observed around f1"
        " (in brackets: were the chair transparent)",
        file=sys.stderr,
    )
    print(table(res), file=sys.stderr)
    for cam in res["cameras"]:
        print(
            f"camera {cam['name']}: the chair fills {100 * cam['pixels_on_chair']:.0f}% of"
            f" its image ({100 * cam['pixels_nearer_than_range_min']:.0f}% nearer than its"
            " minimum range)",
            file=sys.stderr,
        )
    if args.report:
        folder = args.report
        folder.mkdir(parents=True, exist_ok=True)
        sight = Sight(chair)
        for lp in chair.layers:
            plot_layer(chair, sight, lp, res, folder / f"coverage-{lp.name}.png")
        (folder / "coverage.json").write_text(json.dumps(res, indent=1))
        (folder / "coverage.md").write_text(
            f"# Coverage of {chair.name} ({chair.source})\n\nDegrees of bearing observed around"
            " f1 (in brackets: were the chair transparent), `forcefield coverage`:\n\n"
            + markdown(res)
            + "\n"
        )
        print(
            f"wrote {folder}/coverage.json, coverage.md and coverage-<layer>.png", file=sys.stderr
        )
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
