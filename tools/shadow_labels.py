"""Are a twin map's wrong labels in the mapping flight's cast shadows, and on the ground?

For every point of a labelled map (``MAP/labelled``) this takes the twin's true class at its
position (the nearest true top-surface point, 0.25 m samples), its height above the true
terrain, and whether that true surface point lay in the sun's cast shadow when the day mapping
flight flew (a ray toward the sun from it, as the twin's renderer casts them). It prints, per
fused class, how many points carry it wrongly, the share of them in shadow against the share of
all points of their true classes, and their heights above the ground; then, for the ground
classes, how often a shadowed point took an elevated class (tree, building) against a lit one.
Example (docs/mapping.md, "Shadows")::

    python tools/shadow_labels.py data/sites/vic data/map/vic/labelled
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from lightsout import taxonomy as tx
from lightsout.flight import read_flight
from lightsout.semantic_map import read_map
from lightsout.twin import load_site
from lightsout.twin.render import sun_direction
from lightsout.twin.world import World, sample_top_surface

ELEVATED = (tx.BUILDING, tx.TREE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", help="a twin site folder")
    ap.add_argument("labelled", help="the pipeline's labelled map folder (map.yaml + map.ply)")
    a = ap.parse_args()
    site = load_site(a.site)
    world = World(site, night=False)
    time_h = read_flight(f"{a.site}/flights/day_mapping").meta["time_of_day_h"]
    sun, elev = sun_direction(time_h)
    m = read_map(a.labelled)
    keep = m.cls < tx.NUM_CLASSES
    xyz, fused = m.xyz[keep], m.cls[keep]
    txyz, tcls = sample_top_surface(world, 0.25)
    k = cKDTree(txyz[:, :2]).query(xyz[:, :2])[1]
    true, surf = tcls[k], txyz[k]
    shadow = world.occluded(surf + [0, 0, 0.05], np.broadcast_to(sun, surf.shape))
    h = xyz[:, 2] - site.ground_height(xyz[:, 0], xyz[:, 1])
    print(f"{a.site}: {len(xyz)} labelled points, mapping at {time_h:.1f} h, sun "  # noqa: T201
          f"{elev:.0f} deg up, {np.degrees(np.arctan2(sun[0], sun[1])) % 360:.0f} deg from north; "
          f"{shadow.mean():.1%} of points in shadow, {(fused != true).mean():.1%} mislabelled")  # fmt: skip
    print("fused class | wrong | in shadow: wrong / all of their true classes | height above ground, wrong: p10 / p50 / p90 m")  # noqa: T201  # fmt: skip
    for c in range(tx.NUM_CLASSES):
        wrong = (fused == c) & (true != c)
        if wrong.sum() < 50:
            continue
        base = np.isin(true, np.unique(true[wrong])) & (true != c)
        q = np.percentile(h[wrong], [10, 50, 90])
        print(f"{tx.CLASSES[c].name} | {wrong.sum()} | {shadow[wrong].mean():.1%} / "  # noqa: T201
              f"{shadow[base].mean():.1%} | {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}")  # fmt: skip
    elevated = np.isin(fused, ELEVATED)
    print("true ground class | points in shadow / lit | took tree or building: shadow / lit")  # noqa: T201
    for c in (tx.IMPERVIOUS, tx.PERVIOUS, tx.LOW_VEGETATION, tx.WATER):
        t = true == c
        s, lit = t & shadow, t & ~shadow
        if s.sum() < 10 or lit.sum() < 10:
            continue
        print(
            f"{tx.CLASSES[c].name} | {s.sum()} / {lit.sum()} | "  # noqa: T201
            f"{elevated[s].mean():.1%} / {elevated[lit].mean():.1%}"
        )
    for c in ELEVATED:
        t = (true == c) & (fused == c)
        if t.any():
            q = np.percentile(h[t], [1, 5, 50])
            print(f"right {tx.CLASSES[c].name} points, height above ground p1 / p5 / p50: "  # noqa: T201
                  f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} m")  # fmt: skip


if __name__ == "__main__":
    main()
