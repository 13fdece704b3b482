"""swarm sim and swarm scenarios end to end, as a user runs them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from swarm.cli import main
from swarm.config import MAPS, PLUMES, SCENARIO_DIR
from swarm.runlog import BEAM_COLUMNS
from tests.conftest import interrupt_when
from swarm.runlog import read_beams

REPO = Path(__file__).resolve().parents[1]
SIM_CONFIGS = ["random", "hourglass_9_4_4", "cross_9_4_4", "inverted_pyramid_9_8_8",
               "pyramid_9_8_8", "cube_9_8_8", "best_beam", "n_best"]


def swarm(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "swarm.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_sim_with_the_default_method_writes_its_uncertainty(tmp_path):
    """configs/sim/info.yaml: std.npy beside the estimate, finite and positive in free
    voxels, and the coverage figure in summary.json. The run ends on its mission time, and
    its summary's plume error is the saved estimate's, every reading included."""
    import numpy as np

    out = tmp_path / "run"
    p = swarm("sim", "configs/sim/info.yaml", "--set", "max_mission_time_s=30", "--out", str(out))
    assert p.returncode == 0, p.stderr
    std, est = np.load(out / "std.npy"), np.load(out / "estimate.npy")
    assert std.shape == est.shape and np.array_equal(np.isnan(std), np.isnan(est))
    assert (std[~np.isnan(std)] > 0).all() and np.nanmin(est) >= 0.0
    summary = json.loads((out / "summary.json").read_text())
    assert 0.5 < summary["coverage_2std"] <= 1.0 and summary["strategy"] == "info"
    truth, free = np.load(out / "truth.npy"), ~np.isnan(est)
    saved = np.sqrt(np.mean((est[free] - truth[free]) ** 2) / np.mean(truth[free] ** 2))
    assert summary["time_limited"] and summary["plume_error"] == pytest.approx(saved, rel=1e-9)


def test_sim_end_to_end_writes_the_thesis_run_folder(tmp_path):
    out = tmp_path / "run"
    p = swarm("sim", "configs/sim/hourglass_9_4_4.yaml", "--set", "beams=60", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert f"run folder: {out}" in p.stdout and "plume error:" in p.stdout
    assert sorted(f.name for f in out.iterdir()) == ["beams.csv", "config.yaml", "estimate.npy",
                                                     "messages.log", "recording.rrd", "summary.json", "truth.npy"]
    rows = read_beams(out / "beams.csv")
    assert tuple(rows[0].keys()) == BEAM_COLUMNS
    assert len(rows) == 60 and [int(r["beam"]) for r in rows] == list(range(1, 61))
    times = [float(r["time_s"]) for r in rows]
    assert times == sorted(times) and times[0] > 0
    assert all(r["pattern"] == "hourglass_9_4_4" and r["ugv_id"] == "ugv0" for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("beams", "plume_error", "mission_time_s", "ugv_distance_m", "uav_distance_m",
                "wall_time_s", "time_to_error_s"):
        assert key in summary
    assert summary["beams"] == 60
    assert summary["plume_error"] == pytest.approx(float(rows[-1]["plume_error"]), abs=1e-6)
    assert summary["mission_time_s"] == pytest.approx(times[-1], abs=1e-3)
    assert set(summary["time_to_error_s"]) == {"0.5", "0.37", "0.3", "0.2", "0.1"}
    assert summary["noise_sigma"] is None        # the thesis' Tikhonov estimate assumes none
    assert "beams: 60" in (out / "config.yaml").read_text()
    assert "beam 60/60" in (out / "messages.log").read_text()


@pytest.mark.parametrize("name", SIM_CONFIGS)
def test_every_shipped_sim_config_runs(name, tmp_path):
    assert main(["sim", f"configs/sim/{name}.yaml", "--set", "beams=12", "-q",
                 "--out", str(tmp_path / name)]) == 0
    summary = json.loads((tmp_path / name / "summary.json").read_text())
    assert summary["beams"] == 12 and 0 < summary["plume_error"] <= 1.0


@pytest.mark.parametrize("study", sorted(p.name for p in (REPO / "configs" / "studies").glob("*.yaml")))
def test_every_shipped_study_expands_into_valid_configs(study):
    """Every run of every shipped study is a valid mission config (a study checks them all
    before it starts, but only when it is run: a study of hours is where a typo hurts)."""
    from swarm.study import expand, load_study, run_configs

    cfg, base = load_study(REPO / "configs" / "studies" / study)
    runs = expand(cfg)
    assert len(run_configs(base, runs)) == len(runs) > 0


def test_same_config_and_seed_give_identical_beams_csv(tmp_path):
    args = ["sim", "configs/sim/random.yaml", "--set", "beams=40", "-q",
            "--set", "sensor.noise_std=0.05"]
    for k in ("a", "b"):
        assert main(args + ["--out", str(tmp_path / k)]) == 0
    a = (tmp_path / "a" / "beams.csv").read_bytes()
    assert a == (tmp_path / "b" / "beams.csv").read_bytes()
    assert main(args + ["--set", "seed=2", "--out", str(tmp_path / "c")]) == 0
    assert a != (tmp_path / "c" / "beams.csv").read_bytes()


def test_set_overrides_reach_the_run(tmp_path):
    out = tmp_path / "r"
    assert main(["sim", "configs/sim/cross_9_4_4.yaml", "-q", "--out", str(out), "--set", "beams=10",
                 "--set", "scenario.map=M1-1", "--set", "scenario.plume=layered",
                 "--set", "reconstruction.r=0.5", "--set", "seed=7"]) == 0
    cfg = (out / "config.yaml").read_text()
    assert "map: M1-1" in cfg and "plume: layered" in cfg and "r: 0.5" in cfg and "seed: 7" in cfg
    assert json.loads((out / "summary.json").read_text())["scenario"] == "M1-1/layered"


def test_scenarios_list_shows_the_40_combinations():
    p = swarm("scenarios", "list")
    assert p.returncode == 0
    lines = [line for line in p.stdout.splitlines()[1:] if line.strip()]
    assert len(lines) == 40 == len(MAPS) * len(PLUMES)
    assert {line.split()[0] for line in lines} >= {"M2-2/leak_stable", "M0-0/centred"}
    assert all(line.rstrip().endswith("ok") for line in lines)


def test_scenarios_generate_reproduces_the_committed_files(tmp_path):
    p = swarm("scenarios", "generate", "--dir", str(tmp_path))
    assert p.returncode == 0, p.stderr
    for m in MAPS:
        new = Image.open(tmp_path / "maps" / f"{m}.png")
        assert new.mode == "L" and new.size == (200, 200)
        assert np.array_equal(np.asarray(new), np.asarray(Image.open(SCENARIO_DIR / "maps" / f"{m}.png")))
    assert {"leak_unstable", "leak_neutral", "leak_stable"} <= set(PLUMES)
    for pl in PLUMES:
        assert (tmp_path / "plumes" / f"{pl}.npy").read_bytes() == (SCENARIO_DIR / "plumes" / f"{pl}.npy").read_bytes(), pl


@pytest.mark.parametrize("plume", ["leak_unstable", "leak_neutral", "leak_stable"])
def test_leak_plumes_run_with_every_map(plume, tmp_path):
    for m in MAPS:
        out = tmp_path / m
        assert main(["sim", "configs/sim/random.yaml", "--set", "beams=5", "-q", "--out", str(out),
                     "--set", f"scenario.map={m}", "--set", f"scenario.plume={plume}"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["scenario"] == f"{m}/{plume}" and 0 < summary["plume_error"] <= 1.0
        truth = np.load(out / "truth.npy")
        assert np.nanmax(truth) == 1000.0  # ppm: the leak's peak voxel is free in every map (scenario.peak_ppm)


def test_help_explains_the_commands():
    p = swarm("sim", "--help")
    assert p.returncode == 0 and "--set" in p.stdout and "run folder" in p.stdout


def test_ctrl_c_leaves_a_complete_run_folder(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "sim", "configs/sim/random.yaml",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    log = out / "messages.log"
    code, stderr = interrupt_when(proc, lambda: log.exists() and "beam 600/6000" in log.read_text())
    assert code == 130, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and 600 <= summary["beams"] < 6000
    rows = read_beams(out / "beams.csv")
    assert len(rows) == summary["beams"]
    assert not (out / "summary.json.tmp").exists()


def test_progress_lines_when_not_a_terminal(tmp_path):
    p = swarm("sim", "configs/sim/cross_9_4_4.yaml", "--set", "beams=50", "--out", str(tmp_path / "r"))
    assert p.returncode == 0
    assert "beam 50/50" in p.stderr and "beam 5/50" in p.stderr


def test_a_run_that_ends_on_its_mission_time_shows_progress_by_that_time(tmp_path):
    """The default configs cap the beams far above what their mission time measures: the
    progress lines then follow the mission time, about one per tenth of it."""
    p = swarm("sim", "configs/sim/random.yaml", "--set", "beams=100000", "--set", "max_mission_time_s=300",
              "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr
    times = [int(line.split("mission time ")[1].split("/")[0]) for line in p.stderr.splitlines()
             if line.startswith("beam ") and line.endswith("/300 s")]
    assert len(times) >= 7 and times == sorted(times) and times[0] <= 60
    assert "beam" in (tmp_path / "r" / "messages.log").read_text().split("/300 s")[0]


def test_version():
    p = swarm("--version")
    assert p.returncode == 0 and p.stdout.startswith("swarm ")
