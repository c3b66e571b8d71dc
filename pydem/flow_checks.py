"""Validation of a scene's inlets and outlets against its domain, materials and walls."""
from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .inlets import check_inlet, radius_bounds, region_bounds
from .outlets import check_outlet


def check_flow(scene) -> None:
    for i, inlet in enumerate(scene.inlets):
        check_inlet(inlet, scene.domain, scene.materials, i)
        _check_clear_of_walls(scene, i, inlet)
    for i, outlet in enumerate(scene.outlets):
        check_outlet(outlet, scene.domain, i)


def _check_clear_of_walls(scene, i, inlet) -> None:
    """An inlet whose region's centre is inside a wall (or behind it) could never insert there."""
    if not scene.walls:
        return
    from .walls import WallSet
    walls = WallSet.from_scene(scene)
    lo, hi = region_bounds(inlet)
    centre = np.asarray(inlet.centre if inlet.region == "disc" else 0.5 * (np.asarray(lo) + np.asarray(hi)),
                        float)[None]
    r = radius_bounds(inlet)[1]
    for iw in range(len(walls)):
        if walls.overlap(iw, centre, np.array([r]), inlet.start)[0] > 0:
            raise ConfigError(f"inlets[{i}]", tuple(centre[0]), f"the region's centre is inside wall {iw} (or "
                              f"within a particle radius of it): the inlet must lie in the open domain")
