"""Every bad input: one line naming the key or file and what was expected, exit 2, no run folder."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from swarm.cli import main


def run_bad(capsys, tmp_path, *args):
    out = tmp_path / "run"
    code = main(["sim", *args, "-q", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert not out.exists(), "a failed run must not leave a run folder"
    assert len(err.splitlines()) == 1 and err.startswith("swarm: error: ")
    return err


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return str(p)


def test_unknown_key(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, write(tmp_path, "beams: 10\nstrategy: {kind: pattern, pattrens: [x]}\n"))
    assert "strategy.pattrens" in err and "unknown key" in err


def test_unknown_key_from_set(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", "ugv.sped_mps=2")
    assert "ugv.sped_mps" in err


@pytest.mark.parametrize("setting, nearest", [("beam=300", "beams"), ("ugv.speed=2", "ugv.speed_mps"),
                                              ("strategy.knd=info", "strategy.kind")])
def test_an_unknown_key_from_set_blames_the_set_and_suggests_the_nearest(capsys, tmp_path, setting, nearest):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", setting)
    assert err.startswith(f"swarm: error: --set {setting}: ")
    assert "configs/sim/random.yaml" not in err  # the file is fine
    assert f"did you mean {nearest}?" in err


def test_an_unknown_key_in_the_file_blames_the_file_and_suggests_the_nearest(capsys, tmp_path):
    path = write(tmp_path, "beams: 10\nsensor: {noise_sdt: 0.1}\n")
    err = run_bad(capsys, tmp_path, path, "--set", "beams=20")
    assert f"config {path}: sensor.noise_sdt: unknown key (did you mean sensor.noise_std?)" in err


def test_a_key_with_nothing_near_gets_no_suggestion(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", "zzz=1")
    assert "unknown key" in err and "did you mean" not in err


def test_wrong_type(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", "beams=many")
    assert "beams" in err and "integer" in err


@pytest.mark.parametrize("setting,key", [("ugv.speed_mps=-1", "ugv.speed_mps"),
                                         ("uav.speed_mps=0", "uav.speed_mps"),
                                         ("reconstruction.r=0", "reconstruction.r"),
                                         ("reconstruction.r=-2", "reconstruction.r")])
def test_out_of_range(capsys, tmp_path, setting, key):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", setting)
    assert key in err and "greater than 0" in err


@pytest.mark.parametrize("pattern", ["hourglass_12_4_4", "cross_9_10_4", "cube_9_4_12"])
def test_pattern_that_does_not_fit_the_area(capsys, tmp_path, pattern):
    err = run_bad(capsys, tmp_path, "configs/sim/hourglass_9_4_4.yaml", "--set",
                  f"strategy.patterns=[{pattern}]")
    assert "strategy.patterns" in err and pattern in err and "does not fit" in err


def test_malformed_pattern_name(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/sim/hourglass_9_4_4.yaml", "--set",
                  "strategy.patterns=[hourglass_9]")
    assert "strategy.patterns" in err and "<kind>_<height>_<yr>_<xr>" in err


def test_map_png_of_the_wrong_size(capsys, tmp_path):
    path = tmp_path / "small.png"
    Image.fromarray(np.zeros((100, 120), np.uint8), mode="L").save(path)
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.map={path}")
    assert str(path) in err and "120x100 px" in err and "expected 200x200" in err


def test_map_png_of_the_wrong_mode(capsys, tmp_path):
    path = tmp_path / "rgb.png"
    Image.fromarray(np.zeros((200, 200, 3), np.uint8), mode="RGB").save(path)
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.map={path}")
    assert str(path) in err and "'RGB'" in err and "grayscale" in err


def test_plume_of_the_wrong_shape(capsys, tmp_path):
    path = tmp_path / "p.npy"
    np.save(path, np.ones((10, 20, 21)))
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.plume={path}")
    assert str(path) in err and "(10, 20, 21)" in err and "expected (10, 20, 20)" in err


def test_the_fast_simulator_needs_a_plume(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/deploy/field_pair.yaml")
    assert "scenario.plume: null" in err and "swarm sim" in err


def test_swarm_run_needs_a_plume_for_its_simulated_sensors(capsys, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "configs/missions/pair.yaml", "--set", "scenario.plume=null", "-q", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("swarm: error: scenario.plume: null") and "swarm run" in err
    assert not out.exists()


def test_plume_not_3d(capsys, tmp_path):
    path = tmp_path / "p.npy"
    np.save(path, np.ones((20, 20)))
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.plume={path}")
    assert "3-D" in err


def test_missing_config_file(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, str(tmp_path / "nope.yaml"))
    assert "nope.yaml" in err and "not found" in err


def test_invalid_yaml(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, write(tmp_path, "beams: [1,\n"))
    assert "not valid YAML" in err


def test_unknown_map_name(capsys, tmp_path):
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", "scenario.map=M9-9")
    assert "scenario.map" in err and "M0-0" in err


def test_out_dir_that_is_not_empty(capsys, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = main(["sim", "configs/sim/random.yaml", "--set", "beams=5", "-q", "--out", str(out)])
    assert code == 2 and "not an empty folder" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("args, expected", [
    (["--cluster", "sched:8786"], "expected local:N"),
    (["--cluster", "local:0"], "at least one worker"),
    (["--cluster", "local:2", "--jobs", "2"], "give one"),
    (["--jobs", "0"], "expected a count >= 1"),
])
def test_bad_parallel_flags_of_a_study(capsys, tmp_path, args, expected):
    out = tmp_path / "study"
    code = main(["study", "configs/studies/thesis_r.yaml", *args, "-q", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and expected in err, err
    assert not out.exists()


def test_a_cluster_without_dask_says_what_to_install(tmp_path):
    import subprocess
    import sys

    # a real process in which dask.distributed cannot be imported
    code = ("import sys; sys.modules['distributed'] = None; from swarm.cli import main; "
            f"sys.exit(main(['scale', 'configs/sim/random.yaml', '--cluster', 'local:2', '--out', {str(tmp_path / 's')!r}]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[1])
    assert p.returncode == 2
    assert p.stderr.strip() == ("swarm: error: distributed is not installed (--cluster runs on dask.distributed): "
                                "pip install 'plume-swarm[cluster]'")
    assert not (tmp_path / "s").exists()


def _png(gray, filters, damage=False):
    """An 8-bit grayscale PNG of ``gray`` with row r filtered by ``filters[r % len]``."""
    import struct
    import zlib

    def chunk(kind, body):
        crc = zlib.crc32(kind + body) ^ (1 if damage and kind == b"IDAT" else 0)
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)

    h, w = gray.shape
    g = gray.astype(np.int64)
    lines = []
    for r in range(h):
        f = filters[r % len(filters)]
        left = np.r_[0, g[r, :-1]]
        up = g[r - 1] if r else np.zeros(w, np.int64)
        corner = np.r_[0, up[:-1]]
        if f == 0:
            pred = np.zeros(w, np.int64)
        elif f == 1:
            pred = left
        elif f == 2:
            pred = up
        elif f == 3:
            pred = (left + up) // 2
        else:
            p = left + up - corner
            pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - corner)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, corner))
        lines.append(bytes([f]) + ((g[r] - pred) & 0xFF).astype(np.uint8).tobytes())
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"".join(lines))) + chunk(b"IEND", b""))


def test_maps_are_read_without_pillow_as_pillow_reads_them_whatever_the_filters(tmp_path):
    """The map reader (swarm.world, no Pillow in vehicle processes) undoes each of PNG's
    five row filters, mixed in one image, as Pillow does; and every shipped map reads the
    same both ways."""
    import glob
    import io

    from swarm.world import _gray_png

    gray = np.random.default_rng(5).integers(0, 256, (23, 31)).astype(np.uint8)
    for filters in ([0], [1], [2], [3], [4], [0, 1, 2, 3, 4], [4, 3, 2, 1]):
        data = _png(gray, filters)
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), gray)
        assert np.array_equal(_gray_png(data), gray), filters
    from swarm.config import SCENARIO_DIR

    maps = glob.glob(str(SCENARIO_DIR / "maps" / "*.png"))
    assert len(maps) == 5
    for path in maps:
        data = open(path, "rb").read()
        assert np.array_equal(_gray_png(data), np.asarray(Image.open(path)))


def test_a_damaged_map_png_is_named(capsys, tmp_path):
    path = tmp_path / "damaged.png"
    path.write_bytes(_png(np.zeros((200, 200), np.uint8), [0], damage=True))
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.map={path}")
    assert str(path) in err and "not a readable PNG" in err and "CRC" in err
    path.write_bytes(_png(np.zeros((200, 200), np.uint8), [0])[:-20])
    err = run_bad(capsys, tmp_path, "configs/sim/random.yaml", "--set", f"scenario.map={path}")
    assert str(path) in err and "not a readable PNG" in err
