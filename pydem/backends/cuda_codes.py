"""The numbers the CUDA kernels and their host code share (kernels/common.cuh, step.cu, nlist.cu).

Error record (`err`, 32 uint64 words): err[0] the OR of the flags, err[1] the number of reports, then
ERR_RECORDS pairs (step << 8 | flag, row index in the sorted order).
List slots (`hidx`): SLOT_TOUCH | the partner's sorted index, or a wall code (SLOT_MASK - w).
"""
from __future__ import annotations

# error flags (ERR_* of kernels/common.cuh)
ERR_NONFINITE = 1
ERR_LEFT_X = 2
ERR_LEFT_Y = 4
ERR_LEFT_Z = 8
ERR_OVERLAP = 16
ERR_SLOTS = 32
ERR_STALE = 64
ERR_WORDS = 32                 # uint64 words of the record
ERR_RECORDS = 14               # reports kept (the count goes on past it)
ERR_FLAG_BITS = 8              # a report's word: (step << ERR_FLAG_BITS) | flag
ERR_FLAG_MASK = (1 << ERR_FLAG_BITS) - 1
ERR_REPORTS_AT = 2             # err[ERR_REPORTS_AT + 2k]: report k's word, err[ERR_REPORTS_AT + 2k + 1]: its row

# neighbour-list slot entries (SLOT_TOUCH, SLOT_MASK, WALL_CODE, IS_WALL of kernels/common.cuh)
SLOT_TOUCH = 0x80000000        # touching at the last step
SLOT_MASK = 0x7FFFFFFF         # the partner's sorted index, or a wall code
WALL_CODES = 64                # codes above SLOT_MASK - WALL_CODES are walls


def wall_code(w):
    return SLOT_MASK - w


def wall_of_code(code):
    return SLOT_MASK - code


def is_wall_code(code):
    return code > SLOT_MASK - WALL_CODES


# the step kernel's modes (step.cu: one kernel, three entry points)
MODE_STEP = 0                  # dem_step: forces, walls, gravity, leapfrog
MODE_PRIME = 1                 # dem_prime: v(0) -> v(-dt/2) with a(0), no history written
MODE_CONTACTS = 2              # dem_contacts: list the touching partners (a frictionless build's contacts)
STEP_ENTRY = {MODE_STEP: "dem_step", MODE_PRIME: "dem_prime", MODE_CONTACTS: "dem_contacts"}

# the list build's passes (nlist.cu)
BUILD_COUNT = 0                # count each particle's partners (the list's capacity follows)
BUILD_WRITE = 1                # write the list, carrying the history of the old rows by partner

BLOCK = 128                    # threads a block of the host-launched helper kernels (cells, permute, nlist)
MAX_SLOTS = 255                # list slots a particle: hcount is uint8
