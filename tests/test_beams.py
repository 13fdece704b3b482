import numpy as np
from hypothesis import given, settings, strategies as st

from swarm.beams import beam_rows, bresenham_voxels, exact_segments
from swarm.world import build_world

SHAPE = (10, 20, 20)  # nz, ny, nx


def classic_bresenham_3d(a, b):
    """The textbook integer error-accumulator 3-D Bresenham, one voxel per driving step."""
    x, y, z = a
    dx, dy, dz = abs(b[0] - a[0]), abs(b[1] - a[1]), abs(b[2] - a[2])
    sx, sy, sz = (1 if b[i] > a[i] else -1 for i in range(3))
    out = [(x, y, z)]
    if dx >= dy and dx >= dz:
        e1, e2 = 2 * dy - dx, 2 * dz - dx
        while x != b[0]:
            x += sx
            if e1 >= 0:
                y += sy
                e1 -= 2 * dx
            if e2 >= 0:
                z += sz
                e2 -= 2 * dx
            e1 += 2 * dy
            e2 += 2 * dz
            out.append((x, y, z))
    elif dy >= dx and dy >= dz:
        e1, e2 = 2 * dx - dy, 2 * dz - dy
        while y != b[1]:
            y += sy
            if e1 >= 0:
                x += sx
                e1 -= 2 * dy
            if e2 >= 0:
                z += sz
                e2 -= 2 * dy
            e1 += 2 * dx
            e2 += 2 * dz
            out.append((x, y, z))
    else:
        e1, e2 = 2 * dy - dz, 2 * dx - dz
        while z != b[2]:
            z += sz
            if e1 >= 0:
                y += sy
                e1 -= 2 * dz
            if e2 >= 0:
                x += sx
                e2 -= 2 * dz
            e1 += 2 * dy
            e2 += 2 * dx
            out.append((x, y, z))
    return out


def brute_force_chords(p0, p1, voxel_m=1.0):
    """Chord of the segment in every voxel of its bounding box, by slab clipping."""
    d = p1 - p0
    lo = np.floor(np.minimum(p0, p1) / voxel_m).astype(int)
    hi = np.floor(np.maximum(p0, p1) / voxel_m).astype(int)
    length = np.linalg.norm(d)
    out = {}
    for ix in range(lo[0], hi[0] + 1):
        for iy in range(lo[1], hi[1] + 1):
            for iz in range(lo[2], hi[2] + 1):
                t0, t1 = 0.0, 1.0
                for ax, i in enumerate((ix, iy, iz)):
                    a, b = i * voxel_m, (i + 1) * voxel_m
                    if abs(d[ax]) < 1e-15:
                        if not (a <= p0[ax] < b):
                            t0, t1 = 1, 0
                        continue
                    ta, tb = sorted(((a - p0[ax]) / d[ax], (b - p0[ax]) / d[ax]))
                    t0, t1 = max(t0, ta), min(t1, tb)
                if t1 - t0 > 1e-9:
                    out[(ix, iy, iz)] = (t1 - t0) * length
    return out


voxel = st.tuples(st.integers(0, 19), st.integers(0, 19), st.integers(0, 9))
point = st.tuples(st.floats(0.01, 19.99), st.floats(0.01, 19.99), st.floats(0.01, 9.99))


@settings(max_examples=300, deadline=None)
@given(voxel, voxel)
def test_bresenham_matches_the_classic_accumulator(a, b):
    voxels, mask = bresenham_voxels(np.array([a]), np.array([b]))
    got = [tuple(v) for v in voxels[0][mask[0]]]
    assert got == classic_bresenham_3d(a, b)


def test_bresenham_batch_equals_single_lines(rng):
    a = np.stack([rng.integers(0, 20, 50), rng.integers(0, 20, 50), rng.integers(0, 10, 50)], 1)
    b = np.stack([rng.integers(0, 20, 50), rng.integers(0, 20, 50), rng.integers(0, 10, 50)], 1)
    voxels, mask = bresenham_voxels(a, b)
    for i in range(50):
        assert [tuple(v) for v in voxels[i][mask[i]]] == classic_bresenham_3d(tuple(a[i]), tuple(b[i]))


@settings(max_examples=300, deadline=None)
@given(point, point)
def test_exact_traversal_matches_brute_force(p0, p1):
    p0, p1 = np.array(p0), np.array(p1)
    voxels, chord = exact_segments(p0[None], p1[None], SHAPE, 1.0)
    got = {tuple(v): c for v, c in zip(voxels[0], chord[0]) if c > 0}
    want = brute_force_chords(p0, p1)
    # grazing contacts shorter than 1e-6 m may legitimately be dropped by either side
    want = {k: v for k, v in want.items() if v > 1e-6}
    got_big = {k: v for k, v in got.items() if v > 1e-6}
    assert got_big.keys() == want.keys()
    for k in want:
        assert abs(got_big[k] - want[k]) < 1e-7


@settings(max_examples=300, deadline=None)
@given(point, point)
def test_exact_chords_sum_to_the_beam_length(p0, p1):
    p0, p1 = np.array(p0), np.array(p1)
    _, chord = exact_segments(p0[None], p1[None], SHAPE, 1.0)
    assert abs(chord.sum() - np.linalg.norm(p1 - p0)) < 1e-9


def test_bresenham_rows_spread_the_length_evenly(open_world):
    ugv, uav = np.array([[5.5, 5.5, 0.5]]), np.array([[12.5, 9.5, 9.5]])
    rows = beam_rows(open_world, ugv, uav, "bresenham")
    assert rows.valid[0]
    length = np.linalg.norm(uav - ugv)
    assert rows.n_voxels[0] == 10  # max(|7|, |4|, |9|) + 1
    np.testing.assert_allclose(rows.rows.data, length / 10)
    assert abs(rows.rows.sum() - length) < 1e-12


def test_line_of_sight_is_blocked_by_obstacles(busy_world):
    # tall obstacle T1 covers x 9..11, y 3..5 up to 10 m: a beam straight through it
    through = beam_rows(busy_world, np.array([[10.5, 1.5, 0.5]]), np.array([[10.5, 8.5, 9.5]]))
    past = beam_rows(busy_world, np.array([[14.5, 1.5, 0.5]]), np.array([[14.5, 8.5, 9.5]]))
    assert not through.valid[0] and through.rows.nnz == 0
    assert past.valid[0] and past.rows.nnz > 0
    # small obstacle S1 (x 5..6, y 9..10, 5 m tall): blocked low, clear above it
    low = beam_rows(busy_world, np.array([[3.5, 9.5, 0.5]]), np.array([[8.5, 9.5, 2.5]]), "exact")
    high = beam_rows(busy_world, np.array([[5.5, 9.5, 6.5]]), np.array([[5.5, 9.5, 9.5]]), "exact")
    assert not low.valid[0]
    assert high.valid[0]


def test_range_limit(open_world):
    ugv, uav = np.array([[1.5, 1.5, 0.5]]), np.array([[18.5, 18.5, 9.5]])
    assert beam_rows(open_world, ugv, uav, max_range_m=100.0).valid[0]
    assert not beam_rows(open_world, ugv, uav, max_range_m=20.0).valid[0]


def test_many_beams_become_one_sparse_matrix(open_world, rng):
    n = 20000
    ugv = np.c_[rng.integers(1, 19, n) + 0.5, rng.integers(1, 19, n) + 0.5, np.full(n, 0.5)]
    uav = np.c_[rng.integers(0, 20, n) + 0.5, rng.integers(0, 20, n) + 0.5, np.full(n, 9.5)]
    rows = beam_rows(open_world, ugv, uav, "exact")
    assert rows.rows.shape == (n, open_world.n_state)
    np.testing.assert_allclose(np.asarray(rows.rows.sum(axis=1)).ravel()[rows.valid],
                               rows.length_m[rows.valid])
    # a few rows against single-beam calls
    for i in rng.integers(0, n, 5):
        one = beam_rows(open_world, ugv[i:i + 1], uav[i:i + 1], "exact")
        assert (one.rows != rows.rows[i]).nnz == 0


def test_state_vector_excludes_partly_filled_voxels():
    heights = np.zeros((200, 200))
    heights[100:103, 50:52] = 0.3  # 0.2 x 0.3 m patch, 0.3 m tall
    w = build_world(heights, (20, 20, 10), 1.0)
    assert w.occupied[0, 10, 5] and not w.occupied[1, 10, 5]
    assert w.n_state == 20 * 20 * 10 - 1


def test_beam_columns_are_the_sparse_products_to_the_bit(busy_world):
    """beam_columns (a sensor agent's, without scipy) against beam_rows(...).rows @ x: equal
    floats, not merely close, for both traversals, valid and blocked beams, one beam at a
    time and in a batch."""
    from swarm.beams import beam_columns

    rng = np.random.default_rng(7)
    x = rng.random(busy_world.n_state) * 1000
    lo, hi = np.array([0.5, 0.5, 0.5]), np.array([19.5, 19.5, 9.5])
    ugv, uav = rng.uniform(lo, hi, (200, 3)), rng.uniform(lo, hi, (200, 3))
    ugv[:, 2] = 0.5
    for traversal in ("bresenham", "exact"):
        rows = beam_rows(busy_world, ugv, uav, traversal, max_range_m=18.0)
        ref = rows.rows @ x
        batch = beam_columns(busy_world, ugv, uav, x, traversal, max_range_m=18.0)
        assert (batch.column == ref).all() and (batch.valid == rows.valid).all()
        assert (batch.length_m == rows.length_m).all()
        for i in range(0, len(ugv), 7):
            one = beam_columns(busy_world, ugv[i], uav[i], x, traversal, max_range_m=18.0)
            assert one.column[0] == ref[i] and one.valid[0] == rows.valid[i]
        assert 0 < rows.valid.sum() < len(ugv)  # both kinds were checked


def test_a_batch_traversed_again_is_the_same_and_its_own(open_world, busy_world):
    """A small batch traversed twice (a simulated sensor's reading, then the mission core's
    row of it) gives equal rows, which the caller owns: changing one leaves the next alone;
    the same ends in another world are traversed there."""
    ugv, uav = np.array([[3.5, 9.5, 0.5]]), np.array([[8.5, 9.5, 2.5]])
    first = beam_rows(open_world, ugv, uav, "exact")
    first.rows.data[:] = -1.0
    again = beam_rows(open_world, ugv, uav, "exact")
    assert again.valid[0] and (again.rows.data > 0).all()
    assert abs(again.rows.sum() - np.linalg.norm(uav - ugv)) < 1e-12
    assert not beam_rows(busy_world, ugv, uav, "exact").valid[0]   # S1 blocks it there


def test_a_sweep_readings_mean_row_is_scipys_mean_of_its_beams_to_the_bit(busy_world):
    """BeamRows.mean sums each voxel's lengths without a dense row, and gives the floats
    that scipy's mean of the rows gives, in sorted voxel order."""
    import scipy.sparse as sp

    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(200):
        k = int(rng.integers(2, 9))
        ugv = np.repeat([[rng.uniform(0.5, 19.5), rng.uniform(0.5, 19.5), 0.5]], k, axis=0)
        uav = rng.uniform([0.5, 0.5, 2.0], [19.5, 19.5, 9.5]) + np.cumsum(rng.normal(0, 0.3, (k, 3)), axis=0)
        rows = beam_rows(busy_world, ugv, np.clip(uav, 0.5, [19.5, 19.5, 9.5]), "exact")
        if not rows.valid.all():
            continue
        mean, ref = rows.mean().rows, sp.csr_matrix(rows.rows.mean(axis=0))
        assert (mean.indices == ref.indices).all() and (mean.data == ref.data).all()
        checked += 1
    assert checked > 50
