"""Shortest paths on a grid: one breadth-first search for every planner that needs one.

``dzenv.features`` keeps its own search for ``survivor_path``/``charger_path``, which stops at
the first cell found: it runs at every step of the tabular learner.
"""

from __future__ import annotations

from numba import njit

from dzenv.world import OBSTACLE

FAR = 1 << 30  # the distance of a cell the search does not reach


@njit(cache=True)
def breadth_first(grid, sources, n_sources, dist, first, queue, through_obstacles=False):
    """Breadth-first distances from ``sources[:n_sources]`` (cell indices) into ``dist``
    (``FAR`` where unreached), neighbours tried Up, Down, Left, Right; around obstacles, or
    through them where ``through_obstacles`` (the thesis's rules walk onto them).
    ``first[cell]`` is the first move (0-3) of the path found from a single source, -1 at a
    source. Returns how many cells were reached; ``queue`` holds them in the order found."""
    n_rows, n_cols = grid.shape
    dist[:] = FAR
    for i in range(n_sources):
        dist[sources[i]] = 0
        first[sources[i]] = -1
        queue[i] = sources[i]
    head, tail = 0, n_sources
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // n_cols, cell % n_cols
        for a in range(4):
            r2 = r + (-1 if a == 0 else (1 if a == 1 else 0))
            c2 = c + (-1 if a == 2 else (1 if a == 3 else 0))
            if r2 < 0 or r2 >= n_rows or c2 < 0 or c2 >= n_cols:
                continue
            nxt = r2 * n_cols + c2
            if dist[nxt] < FAR or (grid[r2, c2] == OBSTACLE and not through_obstacles):
                continue
            dist[nxt] = dist[cell] + 1
            first[nxt] = a if first[cell] < 0 else first[cell]
            queue[tail] = nxt
            tail += 1
    return tail
