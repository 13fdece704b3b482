"""swarm report, swarm study and swarm scale, as a user runs them."""

import contextlib
import csv
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from swarm.cli import main

REPO = Path(__file__).resolve().parents[1]


def _stop_group(proc):
    """Stop a process and all its descendants (the rerun wrapper starts the viewer binary
    as a child in a process group of its own)."""
    import os
    import signal

    def children(pid):
        out = []
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    with open(f"/proc/{d}/stat") as f:
                        if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                            out.append(int(d))
                except (OSError, ValueError, IndexError):
                    pass
        return out

    tree, todo = [], [proc.pid]
    while todo:
        pid = todo.pop()
        tree.append(pid)
        todo += children(pid)
    for pid in reversed(tree):
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    proc.wait(10)
    for pid in tree[1:]:
        for _ in range(50):
            if not os.path.exists(f"/proc/{pid}"):
                break
            time.sleep(0.1)
        else:
            os.kill(pid, signal.SIGKILL)


def _sim(out, *sets):
    args = ["sim", "configs/sim/cross_9_4_4.yaml", "-q", "--out", str(out), "--set", "beams=40"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0


def test_report_writes_every_plot(tmp_path, capsys):
    _sim(tmp_path / "a")
    _sim(tmp_path / "b", "strategy.patterns=[hourglass_9_2_2]")
    assert main(["report", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "cmp")]) == 0
    for run in ("a", "b"):
        names = sorted(p.name for p in (tmp_path / run / "plots").iterdir())
        assert names == ["distance_vs_time.png", "error_vs_beams.png", "error_vs_time.png",
                         "error_vs_ugv_distance.png", "estimate_3d.png", "slices.png"]
        for p in (tmp_path / run / "plots").iterdir():
            with Image.open(p) as img:
                assert img.size[0] >= 600 and img.size[1] >= 300
    assert sorted(p.name for p in (tmp_path / "cmp").iterdir()) == [
        "error_vs_beams.png", "error_vs_time.png", "error_vs_ugv_distance.png"]


def test_report_on_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no beams.csv" in capsys.readouterr().err


def _random_study(tmp_path, name: str, beams: int, body: str, *flags: str) -> tuple[list[str], Path]:
    """A study of configs/sim/random.yaml with ``body`` (its grid and list) written into
    ``tmp_path``: the ``swarm study`` command with ``flags``, and its study folder."""
    study = tmp_path / f"{name}.yaml"
    study.write_text(f"name: {name}\nbase: {REPO / 'configs/sim/random.yaml'}\nset: {{beams: {beams}}}\n{body}")
    out = tmp_path / "study"
    return [sys.executable, "-m", "swarm.cli", "study", str(study), *flags, "--out", str(out)], out


def test_a_tiny_study_with_two_jobs_writes_its_table_and_resumes(tmp_path):
    cmd, out = _random_study(tmp_path, "tiny", 25, "grid:\n  reconstruction.r: [0.5, 1]\nlist:\n  - {seed: 1}\n"
                             "  - {seed: 2}\n", "--jobs", "2")
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    # each line: the runs done, the time so far and, until the last, the time left at this pace
    assert re.search(r"^runs 1/4 \(\d+ (s|min), about \d+ (s|min) left\)$", p.stderr, re.M), p.stderr
    assert re.search(r"^runs 4/4 \(\d+ (s|min)\)$", p.stderr, re.M), p.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 4 and {r["r"] if "r" in r else r["reconstruction.r"] for r in rows} == {"0.5", "1"}
    assert all(0 < float(r["plume_error"]) <= 1 for r in rows)
    assert (out / "results.md").read_text().count("\n") == 6
    # three comparisons, and the two seeds' median and range over the grid
    assert len(list((out / "plots").iterdir())) == 4 and (out / "plots" / "error_vs_time_by_method.png").exists()
    first = {d.name: (d / "summary.json").stat().st_mtime_ns for d in (out / "runs").iterdir()}
    # resume: an interrupted run is redone, finished ones are skipped
    victim = sorted(first)[0]
    s = json.loads((out / "runs" / victim / "summary.json").read_text())
    s["interrupted"] = True
    (out / "runs" / victim / "summary.json").write_text(json.dumps(s))
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "3 already done" in p.stderr
    again = {d.name: (d / "summary.json").stat().st_mtime_ns for d in (out / "runs").iterdir()}
    assert again[victim] != first[victim]
    assert all(again[k] == first[k] for k in first if k != victim)
    # the same study on a local Dask cluster of 2 workers: the same table and run folders
    # (apart from the wall times), with the same progress display
    dask_out = tmp_path / "dask"
    p = subprocess.run([*cmd[:5], "--cluster", "local:2", "--out", str(dask_out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "runs 0/4" in p.stderr and "runs 4/4" in p.stderr
    assert _without_wall_times(dask_out / "results.csv") == _without_wall_times(out / "results.csv")
    for run in (out / "runs").iterdir():
        assert (dask_out / "runs" / run.name / "beams.csv").read_bytes() == (run / "beams.csv").read_bytes()
        assert (dask_out / "runs" / run.name / "estimate.npy").read_bytes() == (run / "estimate.npy").read_bytes()


def test_a_run_that_cannot_go_on_is_a_failed_row_and_the_study_finishes(tmp_path):
    """A run whose mission stops with an error (here: no beam within a 0.5 m range) does not
    end the study: its row names the error, the other runs finish and are plotted, the
    command exits 1 and says which run failed; resumed, nothing runs again."""
    cmd, out = _random_study(tmp_path, "fails", 20, "list:\n  - {sensor.max_range_m: 100}\n"
                             "  - {sensor.max_range_m: 0.5}\n"
                             "  - {strategy.kind: pattern, strategy.patterns: [cube_9_8_8], scenario.map: M1-1}\n",
                             "--jobs", "1")
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    rows = {"cube" if r["strategy.kind"] == "pattern" else r["sensor.max_range_m"]: r
            for r in csv.DictReader(open(out / "results.csv"))}
    assert rows["100"]["failed"] == "" and int(rows["100"]["beams"]) == 20
    assert rows["0.5"]["failed"].startswith("RuntimeError: no random beam with line of sight")
    assert rows["0.5"]["plume_error"] == ""
    # a pattern the map's free space cannot hold (the configs are valid; building this run is not)
    assert rows["cube"]["failed"].startswith("InputError: strategy.patterns: no placement of cube_9_8_8")
    assert "2 of 3 runs failed" in p.stderr and rows["0.5"]["run"] in p.stderr
    assert (out / "plots" / "error_vs_time_by_method.png").exists()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "3 already done" in p.stderr


def test_a_study_that_stops_cancels_the_runs_not_started():
    """An error that stops a study (here: the first job's) cancels the jobs still queued
    instead of running them for nobody."""
    from concurrent.futures import ThreadPoolExecutor

    from swarm.study import run_all

    ran = []

    def job(key):
        ran.append(key)
        if key == 0:
            raise OSError("disk full")
        time.sleep(0.05)
        return key

    with ThreadPoolExecutor(max_workers=1) as pool:
        try:
            run_all(pool, job, {k: (k,) for k in range(20)}, lambda k, r: None)
        except OSError:
            pass
        else:
            raise AssertionError("the job's error was not raised")
    assert ran[0] == 0 and len(ran) <= 2, ran


def test_study_set_runs_the_study_under_other_conditions(tmp_path, capsys):
    """`--set` adds to the study's set in every run (and names the runs apart from the plain
    study's); a key the study varies itself is a one-line error before anything runs."""
    cmd, out = _random_study(tmp_path, "noisy", 20, "list:\n  - {seed: 1}\n  - {seed: 2}\n", "--jobs", "1")
    args = cmd[3:]
    assert main([*args, "--set", "sensor.noise_std=7.5"]) == 0
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 2
    for run in runs:
        assert "noise_std: 7.5" in (run / "config.yaml").read_text()
    assert "# with --set sensor.noise_std=7.5" in (out / "study.yaml").read_text()
    assert main([*args, "--set", "seed=3"]) == 2
    err = capsys.readouterr().err
    assert "--set seed: the study" in err and "varies seed itself" in err
    assert len(list((out / "runs").iterdir())) == 2


def test_a_resume_finds_runs_whose_names_follow_another_key_order(tmp_path, capsys):
    """A run's folder name lists the study's keys in the order its list first names them; an
    entry removed or reordered changes that order. A resume still finds the finished runs
    (same digest, same config.yaml) and runs only what is new."""
    cmd, out = _random_study(tmp_path, "order", 15, "list:\n  - {seed: 1, name: a}\n  - {seed: 2}\n", "--jobs", "1")
    assert main(cmd[3:]) == 0
    before = sorted(d.name for d in (out / "runs").iterdir())
    (tmp_path / "order.yaml").write_text((tmp_path / "order.yaml").read_text().replace(
        "  - {seed: 1, name: a}\n  - {seed: 2}\n", "  - {name: a, seed: 1}\n  - {seed: 2}\n  - {seed: 3}\n"))
    assert main(cmd[3:]) == 0
    assert "2 already done" in capsys.readouterr().err
    after = sorted(d.name for d in (out / "runs").iterdir())
    renamed = [b for b in before if b.startswith("seed=1_name=a-")]
    assert len(after) == 3 and renamed and renamed[0] not in after
    assert "name=a_seed=1-" + renamed[0].rsplit("-", 1)[1] in after   # the same run, its keys in the new order
    assert len(list(csv.DictReader(open(out / "results.csv")))) == 3


def test_a_killed_study_leaves_no_worker_running(tmp_path):
    """`kill -9` of `swarm study --jobs 2` while both workers are in a run: the workers end
    with it, instead of computing their runs for nobody (they did, minutes each)."""
    import os
    import signal

    import psutil

    cmd, out = _random_study(tmp_path, "killed", 100000, "list:\n  - {seed: 1}\n  - {seed: 2}\n", "--jobs", "2")
    scratch = tmp_path / "scratch"
    scratch.mkdir()  # the workers' temporary run folders: one each once both are in a run
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.DEVNULL, env={**os.environ, "TMPDIR": str(scratch)})
    workers = []
    try:
        deadline = time.monotonic() + 120
        while len(list(scratch.glob("swarm-run-*/*/beams.csv"))) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, "the study ended before both runs started"
            time.sleep(0.05)
        workers = [p for p in psutil.Process(proc.pid).children()
                   if "--multiprocessing-fork" in " ".join(p.cmdline())]
        assert len(workers) == 2
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        _, alive = psutil.wait_procs(workers, timeout=10)
        assert not alive, f"workers still running after their study was killed: {alive}"
    finally:
        for p in [proc, *workers]:
            with contextlib.suppress(psutil.Error, ProcessLookupError):
                p.kill()
    assert not (out / "results.csv").exists()


def _without_wall_times(results_csv):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(open(results_csv))]


def test_a_worker_killed_mid_study_loses_only_its_run(tmp_path):
    """Two identical missions (they differ in name only) on a local cluster of 2 workers;
    one worker is killed while its run is half-way. The scheduler runs it again, and the
    study ends complete, the re-run run equal to the other."""
    import os
    import signal

    import psutil

    cmd, out = _random_study(tmp_path, "twins", 250, "list:\n  - {name: a}\n  - {name: b}\n",
                             "--cluster", "local:2")
    scratch = tmp_path / "scratch"
    scratch.mkdir()  # the workers' temporary run folders, where the test can see them
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(scratch)})
    victim = None
    try:
        deadline = time.monotonic() + 120
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for worker in psutil.Process(proc.pid).children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    beams = [f.path for f in worker.open_files() if f.path.endswith("beams.csv")]
                    if beams and Path(beams[0]).read_text().count("\n") > 50:  # mid-run
                        victim = worker
                        break
            time.sleep(0.05)
        assert victim is not None, "no worker was seen in the middle of a run"
        victim.send_signal(signal.SIGKILL)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "runs 2/2" in err
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 and all(r["beams"] == "250" for r in rows)
    a, b = sorted((out / "runs").iterdir())
    assert (a / "beams.csv").read_bytes() == (b / "beams.csv").read_bytes()
    assert sorted(p.name for p in (out / "runs").iterdir()) == [a.name, b.name]  # no partial copies


def test_scale_runs_for_1_and_2_in_parallel(tmp_path):
    out = tmp_path / "scale"
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "scale", "configs/sim/random.yaml",
                        "--vehicles", "1,2", "--set", "beams=300", "--jobs", "2", "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "runs 1/2" in p.stderr and "runs 2/2" in p.stderr  # study's progress display
    rows = list(csv.DictReader(open(out / "scale.csv")))
    assert [r["N"] for r in rows] == ["1", "2"]
    assert (out / "scale.png").exists() and (out / "scale.md").exists()
    assert float(rows[1]["plume_error"]) < 1


def test_every_run_writes_a_recording_that_loads_back(tmp_path):
    from rerun.chunk import RrdReader

    _sim(tmp_path / "a", "beams=60")
    store = RrdReader(tmp_path / "a" / "recording.rrd").store()
    paths = set(store.schema().entity_paths())
    for entity in ("/world/obstacles", "/plume/truth", "/plume/estimate", "/metrics/plume_error",
                   "/vehicles/ugv0", "/vehicles/uav0", "/beams/all/0", "/paths/ugv0/0",
                   "/legend/colour_scale", "/legend/ticks"):
        assert entity in paths, (entity, sorted(paths))
    timelines = {c for c in store.schema().column_names() if c in ("beam", "mission_time")}
    assert timelines == {"beam", "mission_time"}


def test_the_recordings_colours_are_matplotlibs_viridis_and_its_scale_is_labelled():
    import matplotlib

    from swarm.recording import _VIRIDIS, colour_bar

    want = (np.asarray(matplotlib.colormaps["viridis"](np.linspace(0, 1, 256)))[:, :3] * 255).astype(np.uint8)
    assert np.array_equal(_VIRIDIS, want)
    strip, at, labels = colour_bar(1000.0)
    assert np.array_equal(strip[0, 0], want[-1]) and np.array_equal(strip[-1, 0], want[0])  # vmax on top
    assert labels == ["0", "200", "400", "600", "800", "1000"]
    assert at[0, 1] == len(strip) - 1 and at[-1, 1] == 0 and np.all(at[:, 0] > strip.shape[1])
    assert colour_bar(0.0034)[2] == ["0", "0.001", "0.002", "0.003"]


def test_view_needs_a_recording(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    assert "no recording.rrd" in capsys.readouterr().err


def test_run_streams_live_to_a_rerun_server(tmp_path):
    """swarm run --view-url: a headless rerun gRPC server on loopback takes the live stream;
    the run folder still gets its recording.rrd."""
    import socket
    import time

    from agents.launch import free_port

    port = free_port()
    viewer = Path(sys.executable).parent / "rerun"
    server = subprocess.Popen([str(viewer), "--serve-grpc", "--port", str(port), "--bind", "127.0.0.1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 30
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        out = tmp_path / "run"
        p = subprocess.run([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pair.yaml",
                            "--set", "beams=10", "--speedup", "100", "-q", "--out", str(out),
                            "--view-url", f"rerun+http://127.0.0.1:{port}/proxy"],
                           cwd=REPO, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        assert (out / "recording.rrd").stat().st_size > 1000
        assert json.loads((out / "summary.json").read_text())["beams"] == 10
    finally:
        _stop_group(server)


def test_view_web_serves_the_web_viewer_on_localhost(tmp_path):
    import time
    import urllib.request

    _sim(tmp_path / "a", "beams=20")
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "view", str(tmp_path / "a"), "--web"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        status = None
        deadline = time.time() + 30
        while time.time() < deadline and status is None:
            try:
                with urllib.request.urlopen("http://127.0.0.1:9090/", timeout=1) as r:
                    status = r.status
            except OSError:
                time.sleep(0.3)
        assert status == 200
    finally:
        _stop_group(proc)


def test_the_scale_efficiency_axis_holds_every_point():
    """Efficiencies above 1 (N vehicles doing better than N times one, as 1.38 and 1.48
    have done) stay on the chart, as do the times."""
    from swarm.report import pyplot, scale_figure

    table = [{"N": n, "to_0.5_s": t, "to_0.37_s": t, "to_0.3_s": None, "efficiency": e}
             for n, t, e in ((1, 4000.0, 1.0), (2, 1450.0, 1.38), (4, 675.0, 1.48), (8, 800.0, 0.62))]
    fig, (times, eff) = scale_figure(table, "test")
    lo, hi = eff.get_ylim()
    assert all(lo <= r["efficiency"] <= hi for r in table)
    lo, hi = times.get_ylim()
    assert all(lo <= r["to_0.37_s"] <= hi for r in table)
    pyplot().close(fig)


def test_slices_cut_through_the_centre_of_mass_of_a_flat_topped_plume():
    import numpy as np

    from swarm.report import centre_of_mass

    grid = np.zeros((10, 20, 20))
    grid[1:9, 6:14, 6:14] = 1.0  # flat top: its first maximum is the bottom corner (1, 6, 6)
    grid[0, 0, 0] = np.nan  # an obstacle
    assert centre_of_mass(grid) in {(z, y, x) for z in (4, 5) for y in (9, 10) for x in (9, 10)}


def test_comparison_legends_name_runs_by_what_differs(tmp_path):
    from swarm.report import load_run, run_labels

    _sim(tmp_path / "a", "reconstruction.r=0.5")
    _sim(tmp_path / "b", "reconstruction.r=2")
    assert run_labels([load_run(tmp_path / "a"), load_run(tmp_path / "b")]) == ["r=0.5", "r=2.0"]


def test_error_at_a_time_is_the_last_beams_before_it():
    import numpy as np

    from swarm.report import error_at

    run = {"cols": {"time_s": np.array([5.0, 2.0, 9.0]), "plume_error": np.array([0.6, 0.9, 0.3])}}
    assert list(error_at(run, np.array([0.0, 2.0, 4.0, 5.0, 8.9, 9.0, 100.0]))) == [1.0, 0.9, 0.9, 0.6, 0.6, 0.3, 0.3]
