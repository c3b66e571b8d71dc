"""The raw-state layout checkpoints store (/checkpoint/raw), as plain dicts of arrays.

    id, x, v_half, a_prev, x_ref, radius, mass, material, ...   one row per particle, id order
    history_id, history_partner, history_xi                      contact rows, by (id, partner)
    decomposition_*                                              the owner table of a run on many ranks
    cuda_rows_*                                                  a single GPU's own buffers (its order)
    cuda_rank<r:05d>_*                                           GPU subdomain r's own buffers (IMAGE_PREFIX)

A run on many ranks writes one part a rank (its owned particles); `join_raw` makes them one raw state
and `ranks_that_wrote` says how many ranks a raw state came from.
"""
from __future__ import annotations

import numpy as np

IMAGE_PREFIX = "cuda_rank"        # raw keys of a CUDA subdomain's GPU rows: cuda_rank<r:05d>_<buffer>
DECOMPOSITION_PREFIX = "decomposition_"
HISTORY_PREFIX = "history_"


def join_raw(parts: list) -> dict:
    """raw_state() parts of several ranks (each its owned particles with their own contact rows) as one
    raw_state: particles in id order, history rows by (id, partner). Keys that are one rank's own (its
    GPU image, `cuda_rank<r>_*`) and keys every part holds alike are taken from the part that has them."""
    parts = [p for p in parts if p]
    own_keys = (IMAGE_PREFIX, DECOMPOSITION_PREFIX)
    hist = [k for k in parts[0] if k.startswith(HISTORY_PREFIX)]
    per = [k for k in parts[0] if not k.startswith((HISTORY_PREFIX,) + own_keys)]
    out = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in per + hist}
    o = np.argsort(out["id"], kind="stable")
    for k in per:
        out[k] = out[k][o]
    ho = np.lexsort((out["history_partner"], out["history_id"]))
    for k in hist:
        out[k] = out[k][ho]
    for p in parts:
        out.update({k: v for k, v in p.items() if k.startswith(own_keys)})
    return out


def ranks_that_wrote(raw: dict) -> int:
    """How many ranks wrote a raw state (checkpoint): `decomposition_domains`, else, for checkpoints
    from before it was stored, the owner table's largest rank + 1 (a lower bound: a top rank that
    owned no block is not seen), else 1 (a single-domain run)."""
    ndom, owner = raw.get("decomposition_domains"), raw.get("decomposition_owner")
    if ndom is not None:
        return int(np.asarray(ndom).ravel()[0])
    return int(np.max(owner)) + 1 if owner is not None else 1
