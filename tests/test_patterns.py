import numpy as np
import pytest

from swarm.beams import beam_rows
from swarm.plan.patterns import PatternSpec, place


@pytest.mark.parametrize("kind,count", [("hourglass", 9), ("cross", 5), ("inverted_pyramid", 4),
                                        ("pyramid", 4)])
@pytest.mark.parametrize("h,yr,xr", [(9, 4, 4), (9, 1, 1), (5, 2, 7), (3, 8, 8)])
def test_pattern_beam_counts_and_layers(kind, count, h, yr, xr):
    spec = PatternSpec.parse(f"{kind}_{h}_{yr}_{xr}")
    ugv, uav = spec.offsets()
    assert len(ugv) == len(uav) == count
    assert (ugv[:, 2] == 0).all() and (uav[:, 2] == h).all()
    assert np.abs(ugv[:, 0]).max() <= xr and np.abs(ugv[:, 1]).max() <= yr
    assert np.abs(uav[:, 0]).max() <= xr and np.abs(uav[:, 1]).max() <= yr


@pytest.mark.parametrize("name", ["hourglass_9_4_4", "cross_9_4_4", "hourglass_7_2_5"])
def test_hourglass_and_cross_are_point_mirrored_through_the_centre_column(name):
    ugv, uav = PatternSpec.parse(name).offsets()
    np.testing.assert_array_equal(ugv[:, :2], -uav[:, :2])
    # every beam passes the centre column (x = y = 0) halfway up
    mid = (ugv[:, :2] + uav[:, :2]) / 2
    np.testing.assert_array_equal(mid, 0)


def test_pyramids():
    ugv, uav = PatternSpec.parse("inverted_pyramid_9_8_8").offsets()
    assert (ugv == 0).all()
    assert sorted(map(tuple, uav[:, :2])) == [(-8, -8), (-8, 8), (8, -8), (8, 8)]
    ugv, uav = PatternSpec.parse("pyramid_9_3_2").offsets()
    assert (uav[:, :2] == 0).all()
    assert sorted(map(tuple, ugv[:, :2])) == [(-2, -3), (-2, 3), (2, -3), (2, 3)]


@pytest.mark.parametrize("h,yr,xr", [(9, 1, 1), (9, 8, 8), (6, 2, 3)])
def test_cube_visits_ceiling_and_walls(h, yr, xr):
    ugv, uav = PatternSpec.parse(f"cube_{h}_{yr}_{xr}").offsets()
    assert len(uav) == (2 * xr + 1) * (2 * yr + 1) + 4 * (xr + yr) * (h - 1)
    assert len({tuple(p) for p in uav}) == len(uav)
    assert (ugv == 0).all()
    wall = uav[uav[:, 2] < h]
    assert ((np.abs(wall[:, 0]) == xr) | (np.abs(wall[:, 1]) == yr)).all()
    assert wall[:, 2].min() == 1


def test_cube_9_1_1_has_the_thesis_73_beams():
    assert len(PatternSpec.parse("cube_9_1_1").offsets()[0]) == 73


def test_bad_names_are_rejected():
    for bad in ("hourglass_9_4", "star_9_4_4", "cross_0_1_1", "cross_9_0_1"):
        with pytest.raises(ValueError):
            PatternSpec.parse(bad)


def test_placements_fit_inside_free_space(open_world, busy_world):
    spec = PatternSpec.parse("hourglass_9_4_4")
    centres, ugv, uav = place(spec, open_world.ugv_free, open_world.uav_free)
    # border ring is occupied on the ground: centres 5..14 on each axis
    assert len(centres) == 10 * 10
    assert centres[:, 0].min() == 5 and centres[:, 0].max() == 14
    c2, u2, a2 = place(spec, busy_world.ugv_free, busy_world.uav_free)
    assert 0 < len(c2) < len(centres)
    assert busy_world.ugv_free[u2[..., 1], u2[..., 0]].all()
    assert busy_world.uav_free[a2[..., 2], a2[..., 1], a2[..., 0]].all()


def test_hourglass_beams_have_line_of_sight_in_open_space(open_world):
    spec = PatternSpec.parse("hourglass_9_4_4")
    _, ugv, uav = place(spec, open_world.ugv_free, open_world.uav_free)
    rows = beam_rows(open_world, open_world.centre_m(ugv.reshape(-1, 3)),
                     open_world.centre_m(uav.reshape(-1, 3)))
    assert rows.valid.all()
