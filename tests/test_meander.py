"""The meandering leak plume (scenario.wind, sim/leaks.py): the plume of the moment follows
the wind, the mission's mean is scored, and beams.csv records both errors."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sim.leaks import LEAKS, meander_deg, plume_over_time
from sim.tdlas import SimTDLAS
from swarm.build import build, load_truth
from swarm.cli import main
from swarm.config import load_mission_config
from swarm.errors import InputError
from swarm.estimate import plume_error
from swarm.runlog import read_beams

REPO = Path(__file__).resolve().parents[1]
WIND = ("scenario.plume=leak_neutral", "scenario.wind.meander_deg=15", "scenario.wind.meander_period_s=600")


@pytest.fixture(scope="module")
def moving():
    setup = build(load_mission_config(None, list(WIND)))
    return setup, plume_over_time(setup)


def bearing_deg(setup, x_state) -> float:
    """Direction from the leak's source to the plume's centre of mass, degrees CCW from east."""
    w = setup.world
    nz, ny, nx = w.shape
    iz, iy, ix = np.unravel_index(w.voxel_of_state, (nz, ny, nx))
    sx, sy, _ = LEAKS["leak_neutral"].source_m
    cx = np.sum(x_state * (ix + 0.5)) / x_state.sum() - sx
    cy = np.sum(x_state * (iy + 0.5)) / x_state.sum() - sy
    return math.degrees(math.atan2(cy, cx))


def test_the_plume_of_the_moment_turns_with_the_wind(moving):
    setup, plume = moving
    base = bearing_deg(setup, plume.at(0.0))
    assert meander_deg(150.0, 110.0, 15.0, 600.0) == pytest.approx(125.0)
    # a quarter period on: 15 degrees toward north of the mean; three quarters: 15 south
    assert bearing_deg(setup, plume.at(150.0)) - base == pytest.approx(15.0, abs=2.5)
    assert bearing_deg(setup, plume.at(450.0)) - base == pytest.approx(-15.0, abs=2.5)
    assert bearing_deg(setup, plume.at(600.0)) == pytest.approx(base, abs=0.01)
    # its gas moves: the plume at +15 degrees is not the one at the mean direction
    assert plume_error(plume.at(150.0), plume.at(0.0)) > 0.5


def test_the_mission_mean_averages_the_moments_and_is_wider(moving):
    setup, plume = moving
    brute = np.mean([plume.at(t) for t in np.linspace(0, 600, 1201)], axis=0)
    mean = plume.mean_until(600.0)
    assert np.max(np.abs(mean - brute)) < 0.01 * brute.max()
    assert np.array_equal(plume.mean_until(0.0), plume.at(0.0))
    # spread over the meander: a lower peak (the source's voxel turns with no wind), more
    # voxels holding gas
    assert mean.max() < 0.97 * plume.at(0.0).max()
    assert np.count_nonzero(mean > 10) > 1.5 * np.count_nonzero(plume.at(0.0) > 10)


def test_the_fast_simulator_reads_the_moment_and_scores_the_mean(tmp_path, moving):
    setup, plume = moving
    out = tmp_path / "run"
    args = ["--set", "beams=40", "--set", "strategy.kind=random"] + [a for w in WIND for a in ("--set", w)]
    assert main(["sim", str(REPO / "configs" / "missions" / "pair.yaml"), *args, "--out", str(out), "-q"]) == 0
    rows = read_beams(out / "beams.csv")
    assert len(rows) == 40 and "plume_error_now" in rows[0]
    cfg = load_mission_config(REPO / "configs" / "missions" / "pair.yaml", args[1::2])
    s = build(cfg)
    sensor = SimTDLAS(s.world, load_truth(s), cfg.reconstruction.traversal, cfg.sensor.model, 100.0, 0.0,
                      np.random.default_rng(0), background_ppm=cfg.sensor.background_ppm)
    moments = []
    for r in rows:  # each reading is the column through the plume of its moment
        ugv = [float(r[f"ugv_{a}"]) for a in "xyz"]
        uav = [float(r[f"uav_{a}"]) for a in "xyz"]
        t = float(r["time_s"])
        on_mean, _ = sensor.column(ugv, uav)  # the stored (mean-direction) plume
        now = float((build_rows(s, ugv, uav, cfg) @ plume.at(t))[0]) + cfg.sensor.background_ppm * \
            float(r["beam_length_m"])
        assert float(r["value"]) == pytest.approx(now, rel=1e-5, abs=0.05)  # time_s is rounded to 1 ms
        moments.append(abs(now - on_mean) > 1.0)
    assert sum(moments) > len(rows) // 2
    summary = json.loads((out / "summary.json").read_text())
    estimate, truth = np.load(out / "estimate.npy"), np.load(out / "truth.npy")
    ok = ~np.isnan(truth)
    assert np.allclose(truth[ok], plume.mean_until(summary["mission_time_s"]), atol=1e-9)
    assert summary["plume_error"] == pytest.approx(plume_error(estimate[ok], truth[ok]), rel=1e-9)
    last = rows[-1]
    assert float(last["plume_error_now"]) != pytest.approx(float(last["plume_error"]), abs=1e-3)


def build_rows(setup, ugv, uav, cfg):
    from swarm.beams import beam_rows

    return beam_rows(setup.world, np.array([ugv]), np.array([uav]), cfg.reconstruction.traversal, 100.0).rows


def test_only_leaks_meander():
    with pytest.raises(InputError, match="scenario.wind.meander_deg 10: only the Gaussian leak plumes"):
        build(load_mission_config(None, ["scenario.wind.meander_deg=10"]))
