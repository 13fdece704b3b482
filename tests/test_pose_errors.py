"""Pose errors (sim/gnss.py): their statistics, and that the sensor measures along the true
line while the estimate gets the reported poses, in the fast simulator and the runtime."""

import math
from pathlib import Path

import numpy as np
import pytest

from agents.launch import run_local
from sim.fastsim import FastSim
from sim.gnss import GNSS, GaussMarkov, PoseErrors, pose_errors
from sim.tdlas import SimTDLAS
from swarm.build import build, load_truth, pose_rngs
from swarm.config import load_mission_config
from swarm.runlog import TRUE_POSE_COLUMNS, read_beams

REPO = Path(__file__).resolve().parents[1]


def cfg_of(*overrides):
    return load_mission_config(REPO / "configs" / "missions" / "pair.yaml", list(overrides))


def samples(kind: str, who: str, n_vehicles=40, span_tau=40):
    """GNSS errors of many vehicles at one sample a tenth of a time constant."""
    cfg = cfg_of(f"{who}.gnss={kind}")
    ids = [f"v{i}" for i in range(n_vehicles)]
    ugvs, uavs = (ids, []) if who == "ugv" else ([], ids)
    pe = PoseErrors(cfg, ugvs, uavs, pose_rngs(1, n_vehicles))
    tau = GNSS[kind].tau_s
    t = np.arange(0.0, span_tau * tau, tau / 10)
    return np.array([[pe.gnss_error(v, s) for s in t] for v in ids]), tau


@pytest.mark.parametrize("kind", ["rtk", "standard"])
def test_gnss_errors_have_the_spec_s_size_and_correlation(kind):
    spec = GNSS[kind]
    e, _ = samples(kind, "uav")                                  # (vehicles, times, 3)
    horizontal = math.sqrt(np.mean(e[..., 0] ** 2 + e[..., 1] ** 2))
    assert horizontal == pytest.approx(spec.horizontal_m, rel=0.1)
    assert np.std(e[..., 2]) == pytest.approx(spec.vertical_m, rel=0.1)
    assert abs(np.mean(e[..., 0])) < 0.1 * spec.horizontal_m
    # exponentially correlated: exp(-1) one time constant (10 samples) apart, ~1 at 1 sample
    x = e[..., 0]
    lag = lambda k: np.mean(x[:, :-k] * x[:, k:]) / np.mean(x ** 2)  # noqa: E731
    assert lag(10) == pytest.approx(math.exp(-1), abs=0.08)
    assert lag(1) == pytest.approx(math.exp(-0.1), abs=0.03)
    # a rover's sensor height is known: no vertical error
    rover, _ = samples(kind, "ugv", n_vehicles=3, span_tau=2)
    assert np.all(rover[..., 2] == 0) and np.any(rover[..., 0] != 0)


def test_gnss_none_and_no_jitter_change_nothing_and_jitter_moves_only_the_truth():
    pe = PoseErrors(cfg_of(), ["ugv0"], ["uav0"], pose_rngs(1, 2))
    a, b = np.array([1.5, 2.5, 0.5]), np.array([9.5, 9.5, 5.5])
    assert not pe.enabled and all(x is y for x, y in zip(pe.beam("ugv0", "uav0", a, b, 10.0), (a, b, a, b)))
    pe = PoseErrors(cfg_of("uav.hover_jitter_m=0.3"), ["ugv0"], ["uav0"], pose_rngs(1, 2))
    draws = np.array([pe.beam("ugv0", "uav0", a, b, t) for t in np.arange(0, 4000, 1.0)])
    true_ugv, true_uav, rep_ugv, rep_uav = draws.transpose(1, 0, 2)
    assert np.all(true_ugv == a) and np.all(rep_ugv == a) and np.all(rep_uav == true_uav)
    assert np.std(true_uav - b, axis=0) == pytest.approx([0.3] * 3, rel=0.15)


def test_a_process_is_the_same_whoever_asks_when():
    g1, g2 = (GaussMarkov((1, 1, 1), 300, np.random.default_rng(5)) for _ in range(2))
    late = g1.at(5000.0)
    g2.at(10.0)
    assert np.array_equal(g2.at(5000.0), late)


def _check_sides(setup, rows, min_differ=None):
    """Each reading is the column along the TRUE line; the reported poses carry the GNSS
    error of that time (ideal sensor: readings are exact columns); and the errors matter:
    on at least ``min_differ`` beams (default half) the reported line's column differs."""
    sensor = SimTDLAS(setup.world, load_truth(setup), setup.cfg.reconstruction.traversal, setup.cfg.sensor.model,
                      100.0, 0.0, np.random.default_rng(0), background_ppm=setup.cfg.sensor.background_ppm)
    pe = pose_errors(setup)
    differ = 0
    for r in rows:
        true_ugv = np.array([float(r[c]) for c in TRUE_POSE_COLUMNS[:3]])
        true_uav = np.array([float(r[c]) for c in TRUE_POSE_COLUMNS[3:]])
        rep_ugv = np.array([float(r[f"ugv_{a}"]) for a in "xyz"])
        rep_uav = np.array([float(r[f"uav_{a}"]) for a in "xyz"])
        t = float(r["time_s"])
        assert rep_uav - true_uav == pytest.approx(pe.gnss_error(r["uav_id"], t), abs=2e-3)
        assert rep_ugv - true_ugv == pytest.approx(pe.gnss_error(r["ugv_id"], t), abs=2e-3)
        value = float(r["value"])
        on_true, _ = sensor.column(true_ugv, true_uav)
        assert value == pytest.approx(on_true, rel=1e-3, abs=0.05)
        on_reported, _ = sensor.column(rep_ugv, rep_uav)
        differ += on_reported is None or abs(on_reported - value) > 1.0
    # 1.5 m / 3 m errors move most beams off their voxels
    assert differ >= (len(rows) // 2 if min_differ is None else min_differ), differ


def test_the_fast_simulator_measures_along_the_truth_and_reports_the_gnss_poses(tmp_path, capsys):
    """... and warns, on stderr and in messages.log, that standard fixes do not map."""
    from swarm.cli import main

    out = tmp_path / "run"
    args = ["--set", "beams=30", "--set", "ugv.gnss=standard", "--set", "uav.gnss=standard"]
    assert main(["sim", str(REPO / "configs" / "missions" / "pair.yaml"), *args, "--out", str(out), "-q"]) == 0
    rows = read_beams(out / "beams.csv")
    assert len(rows) == 30 and set(TRUE_POSE_COLUMNS) <= set(rows[0])
    _check_sides(build(cfg_of("ugv.gnss=standard", "uav.gnss=standard")), rows)
    warning = [line for line in capsys.readouterr().err.splitlines() if line.startswith("swarm: warning:")]
    assert len(warning) == 1 and "ugv.gnss and uav.gnss standard" in warning[0] and "RTK" in warning[0]
    assert "WARNING ugv.gnss and uav.gnss standard" in (out / "messages.log").read_text()
    assert cfg_of("ugv.gnss=rtk", "uav.gnss=rtk").warnings == []


async def test_the_runtime_measures_along_the_truth_and_reports_the_gnss_poses(tmp_path):
    setup = build(cfg_of("beams=8", "ugv.gnss=standard", "uav.gnss=standard"))
    out = tmp_path / "run"
    summary = await run_local(setup, out, speedup=100)
    rows = read_beams(out / "beams.csv")
    assert summary["beams"] == 8 and len(rows) == 8
    # the runtime's reading times, and so the GNSS errors they carry (a 300 s process),
    # follow the machine's load at speedup 100: one loaded fresh-clone run had 3 of 8
    # beams off by more than 1 ppm·m, so here at least two
    _check_sides(setup, rows, min_differ=2)
