"""The surface of a pile is one connected curve from a wall or the floor to the apex: a
stretch of the trace that steps up off its neighbours and back down (a falling grain, a
patch of the room behind a transparent cell taken for the pile), or down into the pile and
back up, is not surface.

A step is a change of height between consecutive traced points steeper than any slope a
pile holds (:data:`STEEPEST_DEG`) by more than a grain or two and the trace's noise; the
stretches between steps are compared with those beside them. A stretch that steps away from
the course on both of its sides and is shorter than either neighbour is dropped; the
longest stretch (the pile's own surface) is never dropped. A pile's real features (its
apex, a kink at the foot, an avalanche's front) are continuous at the trace's resolution
and make no step.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["detached_stretches", "STEEPEST_DEG"]

#: no pile's surface is steeper than this between consecutive traced points
STEEPEST_DEG = 70.0


def detached_stretches(x, h, valid, tol_cm, gap_cm):
    """The valid points of short stretches detached from the surface's course.

    Parameters
    ----------
    x, h : ndarray
        The traced points (cm), in order of ``x``.
    valid : ndarray of bool
        Which carry a height.
    tol_cm : float
        The height change beyond the steepest slope that makes a step (a grain or two
        and the noise).
    gap_cm : float
        Consecutive points further apart than this (a stream, a hidden stretch) leave the
        course between them unknown.

    Returns
    -------
    ndarray of bool
        Per point, True where it is dropped: a stretch between steps shorter than the
        stretches it steps off, which steps off on both sides in opposite senses (up and
        back down, down and back up), or steps up off one neighbour with the other side
        unknown (the trace's end or a gap): a grain or a patch above the surface.
    """
    drop = np.zeros(x.size, dtype=bool)
    idx = np.flatnonzero(valid)
    if idx.size < 6:
        return drop
    slope = math.tan(math.radians(STEEPEST_DEG))
    for _ in range(8):
        keep = idx[~drop[idx]]
        if keep.size < 6:
            break
        dh, dx = np.diff(h[keep]), np.diff(x[keep])
        gap = dx > gap_cm
        step = ~gap & (np.abs(dh) > slope * dx + tol_cm)
        if not step.any():
            break
        cuts = np.flatnonzero(step | gap) + 1
        starts = np.concatenate([[0], cuts])
        ends = np.concatenate([cuts, [keep.size]])
        n = ends - starts
        longest = int(np.argmax(n))
        changed = False
        for k in range(len(starts)):
            if k == longest:
                continue
            # each side against the nearest longer stretch: +1 the stretch steps up off
            # it, -1 down, 0 continuous with it, None unknown (the trace's end, a gap)
            sides = []
            for direction in (-1, 1):
                j = k + direction
                while 0 <= j < len(starts) and n[j] <= n[k]:
                    j += direction
                if not 0 <= j < len(starts):
                    sides.append(None)
                    continue
                a_, b_ = (keep[starts[k]], keep[ends[j] - 1]) if direction < 0 else \
                    (keep[ends[k] - 1], keep[starts[j]])
                ddx, ddh = abs(x[b_] - x[a_]), h[a_] - h[b_]
                if ddx > gap_cm:
                    sides.append(None)
                elif abs(ddh) <= slope * ddx + tol_cm:
                    sides.append(0)
                else:
                    sides.append(int(np.sign(ddh)))
            s0, s1 = sides
            # up and back down, or down and back up; or up with the other side unknown
            both = s0 is not None and s0 != 0 and s0 == s1
            one_up = sorted((s0, s1), key=lambda v: v is None) == [1, None]
            if both or one_up:
                drop[keep[starts[k]:ends[k]]] = True
                changed = True
        if not changed:
            break
    return drop
