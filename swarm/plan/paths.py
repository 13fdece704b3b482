"""Grid paths: A* (2-D for the rover, 3-D for the drone), geodesic distances, smoothing.

The grid graph connects each free cell to its 8 (2-D) or 26 (3-D) neighbours. A diagonal
move is allowed only when every cell it sweeps past is free (no corner cutting), and costs
its Euclidean length. A* (Hart, Nilsson & Raphael 1968) and the Dijkstra distances used for
ordering share this one graph, so their lengths agree.
"""

from __future__ import annotations

import heapq
import itertools
import math

from collections import deque

import numpy as np

from swarm.beams import exact_segments

_MAX_ROWS = 2048


class GridGraph:
    """Free-space graph over a 2-D (ny, nx) or 3-D (nz, ny, nx) boolean grid.

    Parameters
    ----------
    free : bool array, 2-D or 3-D, indexed [.., iy, ix]
    cell_m : float
        Cell edge, metres.
    """

    def __init__(self, free: np.ndarray, cell_m: float):
        self.free = np.asarray(free, dtype=bool)
        self.shape = self.free.shape
        self.ndim = self.free.ndim
        self.cell_m = float(cell_m)
        n = self.free.size
        coords = np.indices(self.shape).reshape(self.ndim, -1).T
        rows, cols, wts = [], [], []
        offsets = [o for o in itertools.product((-1, 0, 1), repeat=self.ndim) if any(o)]
        padded = np.pad(self.free, 1, constant_values=False)
        for off in offsets:
            ok = self.free.ravel().copy()
            # every cell swept by the move (all sub-offsets) must be free
            for sub in itertools.product(*[(0, o) if o else (0,) for o in off]):
                if not any(sub):
                    continue
                sl = tuple(slice(1 + s, 1 + s + m) for s, m in zip(sub, self.shape))
                ok &= padded[sl].ravel()
            src = np.flatnonzero(ok)
            dst = np.ravel_multi_index(tuple((coords[src] + np.array(off)).T), self.shape)
            rows.append(src)
            cols.append(dst)
            wts.append(np.full(src.size, self.cell_m * math.sqrt(sum(o * o for o in off))))
        # CSR by hand, in scipy's canonical order (rows, then columns ascending): the vehicle
        # agents walk this graph with A* and need no scipy (docs/benchmarks.md, agent
        # processes); scipy's matrix is made from it only for Dijkstra (``adj``)
        src, dst, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        order = np.lexsort((dst, src))
        dst, w = dst[order], w[order]
        self._adj = None
        # A* reads Python lists (faster than indexing arrays). Their entries share one int
        # object per node and one float per move length instead of one per edge (3-D: 100 000
        # edges, some 6 MB less per graph in every agent process), and are made one at a time
        # (a .tolist() of the whole array would be freed, but not given back to the system)
        node_ids = list(range(n))
        uniq, code = np.unique(w, return_inverse=True)
        lengths = uniq.tolist()
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n))]).tolist()
        self._indices = [node_ids[i] for i in map(int, dst)]
        self._weights = [lengths[c] for c in map(int, code.ravel())]
        self._coords = coords.tolist()
        self._cache: dict[tuple[int, int], tuple[list[int], float]] = {}
        self._smooth_cache: dict[tuple[int, int], list[int]] = {}
        self._dist_rows: dict[int, np.ndarray] = {}

    @property
    def adj(self):
        """The adjacency as a scipy.sparse CSR matrix (n, n) of move lengths, metres."""
        if self._adj is None:
            import scipy.sparse as sp

            n = self.free.size
            self._adj = sp.csr_matrix((self._weights, self._indices, self._indptr), shape=(n, n))
        return self._adj

    def reachable(self, start: int) -> np.ndarray:
        """Free cells reachable from node ``start`` (a bool array of the grid's shape):
        those at a finite geodesic distance, found by a breadth-first walk."""
        seen = np.zeros(self.free.size, dtype=bool)
        seen[start] = True
        todo = deque([start])
        indptr, indices = self._indptr, self._indices
        while todo:
            u = todo.popleft()
            for v in indices[indptr[u]:indptr[u + 1]]:
                if not seen[v]:
                    seen[v] = True
                    todo.append(v)
        return seen.reshape(self.shape)

    def largest_region(self) -> np.ndarray:
        """The largest set of free cells connected by moves (a bool array of the grid's
        shape; the first in cell order among equals). Breadth-first walks, without scipy:
        a vehicle agent's process builds it and must not import scipy."""
        best, size = np.zeros(self.shape, dtype=bool), 0
        seen = ~self.free
        for start in np.flatnonzero(self.free.ravel()):
            if seen.flat[start]:
                continue
            region = self.reachable(int(start))
            seen |= region
            if (n := int(region.sum())) > size:
                best, size = region, n
        return best

    def node(self, idx) -> int:
        """Flat node number of an index tuple in array order ([iz,] iy, ix)."""
        return int(np.ravel_multi_index(tuple(int(i) for i in idx), self.shape))

    def index(self, node: int) -> tuple[int, ...]:
        return tuple(self._coords[node])

    def _heuristic(self, a: int, b: int) -> float:
        d = sorted((abs(p - q) for p, q in zip(self._coords[a], self._coords[b])), reverse=True)
        if self.ndim == 2:
            h = d[0] + (math.sqrt(2) - 1) * d[1]
        else:
            h = d[0] + (math.sqrt(2) - 1) * d[1] + (math.sqrt(3) - math.sqrt(2)) * d[2]
        return h * self.cell_m

    def astar(self, start: int, goal: int) -> tuple[list[int], float]:
        """Shortest path between two free nodes.

        Parameters
        ----------
        start, goal : int
            Flat node numbers.

        Returns
        -------
        path : list of int
            Nodes from start to goal inclusive.
        length_m : float
            Path length, metres; ``inf`` (and an empty path) if unreachable.

        References
        ----------
        P. E. Hart, N. J. Nilsson, B. Raphael, "A formal basis for the heuristic
        determination of minimum cost paths", IEEE Trans. SSC 4(2), 1968.
        """
        key = (start, goal)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if start == goal:
            return [start], 0.0
        indptr, indices, weights = self._indptr, self._indices, self._weights
        g = {start: 0.0}
        parent = {start: -1}
        tie = itertools.count()
        heap = [(self._heuristic(start, goal), next(tie), start)]
        closed = set()
        found = False
        while heap:
            _, _, u = heapq.heappop(heap)
            if u == goal:
                found = True
                break
            if u in closed:
                continue
            closed.add(u)
            gu = g[u]
            for k in range(indptr[u], indptr[u + 1]):
                v = indices[k]
                gv = gu + weights[k]
                if gv < g.get(v, math.inf) - 1e-12:
                    g[v] = gv
                    parent[v] = u
                    heapq.heappush(heap, (gv + self._heuristic(v, goal), next(tie), v))
        if not found:
            result: tuple[list[int], float] = ([], math.inf)
        else:
            path = [goal]
            while path[-1] != start:
                path.append(parent[path[-1]])
            path.reverse()
            result = (path, g[goal])
        if len(self._cache) > 200_000:
            self._cache.clear()
        self._cache[key] = result
        return result

    def distances(self, sources: list[int]) -> np.ndarray:
        """Geodesic distances (len(sources), n_nodes) in metres from each source node.

        Rows are cached per source (at most ``_MAX_ROWS``), since planners revisit the
        same points again and again.
        """
        sources = [int(s) for s in sources]
        missing = sorted({s for s in sources if s not in self._dist_rows})
        if missing:
            if len(self._dist_rows) + len(missing) > _MAX_ROWS:
                self._dist_rows.clear()
                missing = sorted(set(sources))
            from scipy.sparse.csgraph import dijkstra

            rows = dijkstra(self.adj, directed=True, indices=np.asarray(missing))
            self._dist_rows.update(zip(missing, rows))
        return np.stack([self._dist_rows[s] for s in sources])

    def smooth(self, path: list[int]) -> list[int]:
        """String-pull a grid path: keep only the waypoints needed for straight free segments.

        Greedy: from each kept waypoint jump to the farthest later waypoint that a straight
        segment reaches through free cells only.
        """
        if len(path) <= 2:
            return list(path)
        key = (path[0], path[-1])
        hit = self._smooth_cache.get(key)
        if hit is not None and self._cache.get(key, ([],))[0] is path:
            return hit
        keep = [path[0]]
        i = 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1 and not self._straight(path[i], path[j]):
                j -= 1
            keep.append(path[j])
            i = j
        if len(self._smooth_cache) > 200_000:
            self._smooth_cache.clear()
        self._smooth_cache[key] = keep
        return keep

    def _straight(self, a: int, b: int) -> bool:
        pa = (np.array(self._coords[a][::-1], float) + 0.5) * self.cell_m
        pb = (np.array(self._coords[b][::-1], float) + 0.5) * self.cell_m
        shape = self.shape if self.ndim == 3 else (1,) + self.shape
        if self.ndim == 2:
            pa, pb = np.append(pa, 0.5 * self.cell_m), np.append(pb, 0.5 * self.cell_m)
        vox, chord = exact_segments(pa[None], pb[None], shape, self.cell_m)
        vox = vox[0][chord[0] > 0]
        free = self.free if self.ndim == 3 else self.free[None]
        return bool(free[vox[:, 2], vox[:, 1], vox[:, 0]].all())

    def positions_m(self, path: list[int]) -> np.ndarray:
        """Cell centres of path nodes as (len(path), ndim) metres in (x, y[, z]) order."""
        return (np.array([self._coords[p][::-1] for p in path], float) + 0.5) * self.cell_m
