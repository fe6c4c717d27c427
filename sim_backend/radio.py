"""The simulated radio: who can reach whom at a step.

Robots that are alive and not jammed (by a comm zone) or cut (by an injected fault) share
one channel — the paper assumes no range limit — so they form one group; every other live
robot is alone. A partition fault splits the channel into the sides it names.
"""

from __future__ import annotations


def groups(alive: list[int], jammed: set[int], cut: set[int] = frozenset(),
           sides: list[set[int]] | None = None) -> list[list[int]]:
    """Groups of robot ids, each sorted, ordered by their lowest id."""
    connected = [i for i in sorted(alive) if i not in jammed and i not in cut]
    out: list[list[int]] = []
    if sides:
        placed: set[int] = set()
        for side in sides:
            g = [i for i in connected if i in side]
            placed.update(g)
            if g:
                out.append(g)
        out += [[i] for i in connected if i not in placed]
    elif connected:
        out.append(connected)
    out += [[i] for i in sorted(alive) if i in jammed or i in cut]
    return sorted(out, key=lambda g: g[0])
