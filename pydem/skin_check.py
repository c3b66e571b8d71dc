"""When a GPU run reads its path maximum and rebuilds its list: the rule one GPU and decomposed GPU runs
share, so that both rebuild on the same steps (and a run on one subdomain is the one-GPU run).

The kernels keep each particle's path length since the last list build; the host reads the largest
every few steps, the interval chosen from its recent growth, and the kernels flag any particle whose
path passes skin/2 (where the list could miss a contact), so a late read never goes unnoticed."""
from __future__ import annotations

from typing import Callable

LONGEST = 16        # steps a read may leave unchecked
IDLE = 8            # ... when nothing moved since the last read (which says little of the next steps)


def next_check(path: float, path_prev: float, since_check: int, interval: int, skin: float,
               wall_travel: Callable[[int], float] | None = None) -> tuple[bool, int]:
    """(rebuild now, steps to the next read) at a read of the path maximum `path`; `path_prev` and
    `since_check`: the last read's path and the steps since; `interval`: the steps this read came after;
    `wall_travel(k)`: the moving walls' travel from the list build to k steps from now (None: no wall
    moves). Rebuild at 0.4 skin, or sooner when the next read could find the path already past skin/2
    (fast particles move a good part of the skin in a step)."""
    half_skin = 0.4 * skin
    wall = wall_travel(max(interval, 1)) if wall_travel else 0.0
    step_rate = (path - path_prev) / since_check if since_check else 0.0
    if path > half_skin or wall > half_skin or path + 2.0 * max(step_rate, 0.0) * max(interval, 1) > 0.5 * skin:
        return True, 1
    # the path may speed up (collisions, gravity): a 4x margin on its recent rate
    if since_check and step_rate > 0:
        interval = int(max(1, min(LONGEST, (half_skin - path) / (4.0 * step_rate))))
    elif since_check:
        interval = IDLE
    while wall_travel and interval > 1 and wall_travel(interval) > half_skin:
        interval //= 2                 # a wall near the list's reach: read sooner
    return False, interval
