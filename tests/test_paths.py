import math

import numpy as np
from hypothesis import given, settings, strategies as st
from scipy.sparse.csgraph import dijkstra

from swarm.plan.paths import GridGraph


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(7, 9), (4, 5, 6)]), st.floats(0.0, 0.4))
def test_astar_is_optimal_on_small_grids(seed, shape, density):
    rng = np.random.default_rng(seed)
    free = rng.random(shape) >= density
    g = GridGraph(free, 1.0)
    nodes = np.flatnonzero(free.ravel())
    if len(nodes) < 2:
        return
    a, b = rng.choice(nodes, 2, replace=False)
    path, length = g.astar(int(a), int(b))
    ref = dijkstra(g.adj, indices=int(a))[int(b)]
    if math.isinf(ref):
        assert path == [] and math.isinf(length)
        return
    assert abs(length - ref) < 1e-9
    assert path[0] == a and path[-1] == b
    # the path is made of graph edges whose weights add up to its length
    total = sum(g.adj[u, v] for u, v in zip(path, path[1:]))
    assert abs(total - length) < 1e-9
    assert all(free.ravel()[p] for p in path)


def test_no_corner_cutting_between_obstacles():
    free = np.ones((3, 3), bool)
    free[0, 1] = free[1, 0] = False  # the diagonal (0,0)->(1,1) squeezes between them
    g = GridGraph(free, 1.0)
    path, length = g.astar(g.node((0, 0)), g.node((1, 1)))
    assert path == [] and math.isinf(length)


def test_drone_flies_over_small_obstacles_and_around_tall_ones(busy_world):
    g = GridGraph(busy_world.uav_free, 1.0)
    # across small obstacle S1 (x 5..6, y 9..10, 5 m tall) at 2.5 m: must climb or go round
    _, low = g.astar(g.node((2, 9, 3)), g.node((2, 9, 8)))
    assert low > 5.0
    # at 6.5 m it flies straight over
    _, high = g.astar(g.node((6, 9, 3)), g.node((6, 9, 8)))
    assert abs(high - 5.0) < 1e-9
    # tall T1 (x 9..11, y 3..5, 10 m) blocks every layer
    assert not busy_world.uav_free[:, 3:5, 9:11].any()


def test_smoothing_keeps_only_needed_corners(busy_world):
    g = GridGraph(busy_world.ugv_free, 1.0)
    path, length = g.astar(g.node((4, 7)), g.node((4, 13)))  # (iy, ix): around tall T1
    smooth = g.smooth(path)
    assert smooth[0] == path[0] and smooth[-1] == path[-1]
    assert 2 < len(smooth) < len(path)
    pts = g.positions_m(smooth)
    assert np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() <= length + 1e-9
    for a, b in zip(smooth, smooth[1:]):
        assert g._straight(a, b)


def test_open_space_path_is_straight(open_world):
    g = GridGraph(open_world.ugv_free, 1.0)
    path, _ = g.astar(g.node((2, 2)), g.node((15, 9)))
    assert len(g.smooth(path)) == 2


def test_distance_rows_survive_cache_eviction(open_world, monkeypatch):
    import swarm.plan.paths as paths

    monkeypatch.setattr(paths, "_MAX_ROWS", 3)
    g = GridGraph(open_world.ugv_free, 1.0)
    nodes = [g.node((2, i)) for i in range(2, 8)]
    g.distances(nodes[:2])
    d = g.distances(nodes[:4])  # overflows the cache while two rows are cached
    ref = dijkstra(g.adj, indices=nodes[:4])
    np.testing.assert_array_equal(d, ref)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(7, 9), (4, 5, 6)]), st.floats(0.0, 0.5))
def test_the_graph_is_scipys_csr_and_reachable_is_dijkstras(seed, shape, density):
    """The adjacency is built without scipy (vehicle agents do without it): the same arrays,
    in the same order, as scipy's CSR from the same edges; and the breadth-first reachable
    set is the set at a finite Dijkstra distance."""
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    free = rng.random(shape) >= density
    g = GridGraph(free, 1.0)
    coo = g.adj.tocoo()
    ref = sp.csr_matrix((coo.data, (coo.row, coo.col)), shape=g.adj.shape)  # scipy's own ordering
    assert g._indptr == ref.indptr.tolist() and g._indices == ref.indices.tolist()
    assert g._weights == ref.data.tolist()
    nodes = np.flatnonzero(free.ravel())
    if len(nodes):
        start = int(rng.choice(nodes))
        assert (g.reachable(start).ravel() == np.isfinite(dijkstra(g.adj, indices=start))).all()
