"""``recording.rrd``: a rerun recording of a run (world, plume, beams, vehicles, error).

Entities (mission frame, metres; timelines ``mission_time`` (s) and ``beam``):

* ``world/obstacles``: occupied voxels as boxes (static);
* ``plume/truth``: the true plume, voxels coloured by concentration (static, when known);
* ``plume/estimate``: the current estimate, voxels above 5 % of the plume's peak, coloured
  by concentration; logged every ``estimate_every`` beams and at the end;
* ``beams/all/<k>``: the beams measured since update k-1, as lines coloured by their value
  (together: every beam so far);
* ``plume/std``: the estimate's posterior standard deviation, at the end (smooth);
* ``vehicles/<id>``: each vehicle's position at its beams, a labelled marker; ``paths/<id>/<k>``
  its path, in pieces;
* ``metrics/plume_error``: the plume error as a time series on the mission clock, with the
  thresholds 0.5, 0.37 and 0.3 as ``metrics/threshold_<t>``;
* ``legend/colour_scale``: the colour bar that truth, estimate and std share, and
  ``legend/ticks`` its labelled ticks, in ppm above the background (static);
* ``units``: the units of it all (swarm.world.UNITS): concentrations in ppm above the
  ambient background, beam values in ppm·m.

The recording carries its blueprint (:func:`blueprint`): the viewer opens on truth,
estimate and uncertainty side by side, each with the obstacles and the vehicles, the colour
bar, and the plume error over the whole mission on a fixed 0-1 axis.

Per-beam data is buffered and sent in columns (``send_columns``) at each update: logging
row by row tripled the time of a 6000-beam fast-simulator run.

A recording is an observer of the mission: a sink that fails (a live viewer closed or
crashed, a server that accepted and then died) costs one warning line, never the mission
or its run folder.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

import numpy as np

from swarm.errors import require
from swarm.tally import MARKED_THRESHOLDS
from swarm.world import UNITS, World




def rerun():
    """The rerun module (InputError if it is not installed). Import it through here: its
    log lines (several per failed gRPC attempt) would bury the one warning a lost viewer
    costs, and rerun reads RUST_LOG once, at its first import (kept if the user set it)."""
    os.environ.setdefault("RUST_LOG", "warn,re_grpc_client=off,re_sdk=off")
    return require("rerun")


DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"


def has_display() -> bool:
    """Whether a native (windowed) viewer can open here: on Linux and the BSDs, an X or
    Wayland display is set (macOS and Windows always have their own)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _viewer_binary() -> str:
    import shutil

    from swarm.errors import InputError

    viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(viewer).exists():
        raise InputError("the rerun viewer is not installed (pip install rerun-sdk)")
    return viewer


def viewer_command(rrd: Path | None, web: bool = False, port: int | None = None) -> list[str]:
    """The ``rerun`` command line for a native viewer (of ``rrd``, or waiting for a live
    stream on ``port``) or, with ``web``, the web viewer. Always bound to 127.0.0.1: rerun's
    own default, 0.0.0.0, would offer the recording to the whole network."""
    cmd = [_viewer_binary()] + ([str(rrd)] if rrd is not None else [])
    if port is not None:
        cmd += ["--port", str(port)]
    if web:
        cmd += ["--web-viewer"]
    return cmd + ["--bind", "127.0.0.1"]


NO_DISPLAY = "no display here for the native rerun viewer"


def ensure_viewer(url: str = DEFAULT_VIEWER_URL) -> str:
    """A viewer listening at ``url``: the one already running, or a native viewer started
    here. Raises InputError (one line) when neither is possible."""
    import socket
    import subprocess
    import time
    from urllib.parse import urlparse

    from swarm.errors import InputError

    u = urlparse(url.replace("rerun+", "", 1))
    host, port = u.hostname or "127.0.0.1", u.port or 9876

    def listening() -> bool:
        with socket.socket() as s:
            s.settimeout(0.3)
            return s.connect_ex((host, port)) == 0

    if listening():
        return url
    if host not in ("127.0.0.1", "localhost"):
        raise InputError(f"--view: no rerun viewer at {url} and none can be started here")
    if not has_display():  # it would listen for a moment and then die without a window
        raise InputError(f"--view: {NO_DISPLAY}; start `rerun --serve-web --bind 127.0.0.1` and "
                         f"pass --view-url {DEFAULT_VIEWER_URL}")
    proc = subprocess.Popen(viewer_command(None, port=port), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    for _ in range(50):
        if listening():
            return url
        if proc.poll() is not None:
            err = (proc.stderr.read() or b"").decode(errors="replace").strip().splitlines()
            why = err[-1] if err else f"exit code {proc.returncode}"
            raise InputError(f"--view: the rerun viewer did not start ({why}); start one with "
                             f"`rerun` on a machine with a display, or `rerun --serve-web`, "
                             f"and pass its URL to --view-url")
        time.sleep(0.1)
    raise InputError(f"--view: the rerun viewer did not come up at {url} within 5 s")


_THRESHOLD_COLOURS = ([200, 80, 80], [220, 160, 40], [90, 170, 90])


_VIRIDIS = np.frombuffer(bytes.fromhex(
    "44015444025544035745055845065a45085b46095c460b5e460c5f460e61470f62471163471265471466471567471669"
    "47186a48196b481a6c481c6e481d6f481e70482071482172482273482374472575472676472777472878472a79472b7a"
    "472c7b462d7c462f7c46307d46317e45327f45347f453580453681443781443982433a83433b83433c84423d84423e85"
    "4240854141864142864043874044873f45873f47883e48883e49893d4a893d4b893d4c893c4d8a3c4e8a3b508a3b518a"
    "3a528b3a538b39548b39558b38568b38578c37588c37598c365a8c365b8c355c8c355d8c345e8d345f8d33608d33618d"
    "32628d32638d31648d31658d31668d30678d30688d2f698d2f6a8d2e6b8e2e6c8e2e6d8e2d6e8e2d6f8e2c708e2c718e"
    "2c728e2b738e2b748e2a758e2a768e2a778e29788e29798e287a8e287a8e287b8e277c8e277d8e277e8e267f8e26808e"
    "26818e25828e25838d24848d24858d24868d23878d23888d23898d22898d228a8d228b8d218c8d218d8c218e8c208f8c"
    "20908c20918c1f928c1f938b1f948b1f958b1f968b1e978a1e988a1e998a1e998a1e9a891e9b891e9c891e9d881e9e88"
    "1e9f881ea0871fa1871fa2861fa38620a48520a58521a68521a78422a78423a88323a98224aa8225ab8126ac8127ad80"
    "28ae7f29af7f2ab07e2bb17d2cb17d2eb27c2fb37b30b47a32b57a33b67935b77836b87738b97639b9763bba753dbb74"
    "3ebc7340bd7242be7144be7045bf6f47c06e49c16d4bc26c4dc26b4fc36951c46853c56755c66657c66559c7645bc862"
    "5ec96160c96062ca5f64cb5d67cc5c69cc5b6bcd596dce5870ce5672cf5574d05477d05279d1517cd24f7ed24e81d34c"
    "83d34b86d44988d5478bd5468dd64490d64392d74195d73f97d83e9ad83c9dd93a9fd938a2da37a5da35a7db33aadb32"
    "addc30afdc2eb2dd2cb5dd2bb7dd29bade27bdde26bfdf24c2df22c5df21c7e01fcae01ecde01dcfe11cd2e11bd4e11a"
    "d7e219dae218dce218dfe318e1e318e4e318e7e419e9e419ece41aeee51bf1e51cf3e51ef6e61ff8e621fae622fde724"
), np.uint8).reshape(256, 3)
"""matplotlib's viridis colour map (van der Walt & Smith, CC0) at 256 levels, as uint8 RGB:
here rather than from matplotlib, whose import and a drawn colour bar cost 0.74 s of CPU
in every process that records (tests/test_report_study.py checks it against matplotlib)."""


def _colours(values: np.ndarray, vmax: float) -> np.ndarray:
    """Viridis RGB (uint8) for values in 0 .. vmax."""
    idx = np.clip(np.asarray(values, float) / (vmax or 1.0), 0, 1) * 255
    return _VIRIDIS[idx.astype(int)]


def colour_ticks(vmax: float, most: int = 6) -> np.ndarray:
    """Round tick values 0 .. ``vmax``, at most ``most`` of them (steps of 1, 2, 2.5 or 5
    times a power of ten)."""
    if not vmax > 0:
        return np.array([0.0])
    for step in (m * 10.0 ** e for e in range(int(np.floor(np.log10(vmax))) - 1, 400)
                 for m in (1.0, 2.0, 2.5, 5.0)):
        if vmax / step < most:
            return np.arange(0.0, vmax * (1 + 1e-9), step)
    return np.array([0.0, vmax])


def colour_bar(vmax: float, height: int = 256, width: int = 24):
    """The colour scale 0 .. ``vmax`` (rerun has no colour bar of its own for 3-D views): an
    RGB strip (height x width x 3, uint8, ``vmax`` at the top) and its ticks, as pixel
    positions (K, 2) beside the strip and their labels."""
    level = np.linspace(255, 0, height).round().astype(int)
    strip = np.repeat(_VIRIDIS[level][:, None, :], width, axis=1)
    ticks = colour_ticks(vmax)
    rows = (1 - ticks / (vmax if vmax > 0 else 1.0)) * (height - 1)
    return strip, np.stack([np.full(len(ticks), width + 4.0), rows], axis=1), [f"{t:g}" for t in ticks]


def blueprint(with_std: bool = False):
    """The layout the viewer opens on (rerun.blueprint).

    Top: the true plume and the estimate (and, with ``with_std``, the posterior std) side
    by side, each with the obstacles and the vehicles as labelled markers at their current
    poses; the beams and the paths with the estimate only (everywhere they hide the plume);
    the shared colour bar at the right.
    Bottom: the plume error over the whole mission (not a sliding window) on a fixed 0-1
    axis, with the threshold lines."""
    rrb = require("rerun.blueprint")

    # the 3-D views look at the area from the south-west, above: the rovers' corner
    eye = dict(position=[-14.0, -18.0, 22.0], look_target=[10.0, 10.0, 3.0], eye_up=[0.0, 0.0, 1.0])
    common = ["+ /world/**", "+ /vehicles/**"]

    def view(name, plume, extra=()):
        return rrb.Spatial3DView(name=name, origin="/", contents=[*common, f"+ /plume/{plume}", *extra],
                                 eye_controls=rrb.EyeControls3D(**eye), line_grid=rrb.LineGrid3D(visible=False))

    views = [view("truth", "truth"), view("estimate", "estimate", ["+ /beams/**", "+ /paths/**"])]
    if with_std:
        views.append(view("uncertainty (posterior std)", "std"))
    legend = rrb.Spatial2DView(name="ppm above background", origin="/legend")
    everything = rrb.TimeRangeBoundary.infinite()
    error = rrb.TimeSeriesView(
        name="plume error", origin="/metrics",
        axis_y=rrb.ScalarAxis(range=(0.0, 1.0), zoom_lock=True),
        axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(start=everything, end=everything)),
        time_ranges=[rrb.VisibleTimeRange("mission_time", start=everything, end=everything),
                     rrb.VisibleTimeRange("beam", start=everything, end=everything)],
        plot_legend=rrb.PlotLegend(visible=True))
    top = rrb.Horizontal(*views, legend, column_shares=[1.0] * len(views) + [0.25])
    return rrb.Blueprint(rrb.Vertical(top, error, row_shares=[3.0, 1.0]),
                         rrb.TimePanel(timeline="mission_time", state="collapsed"), collapse_panels=True)


class Recorder:
    """Writes one run's recording to ``path`` as the run goes.

    Parameters
    ----------
    path : Path
        ``RUN_DIR/recording.rrd``.
    world : World
    truth : (n_state,) float or None
    estimate_every : int
        Beams between estimate (and all-beams) updates.
    live_url : str or None
        Also stream to the rerun viewer (or gRPC server) at this URL (``swarm run --view``).
    on_warning : callable or None
        Called once with a one-line message when a sink fails (default: print it to stderr).
    """

    def __init__(self, path: Path, world: World, truth: np.ndarray | None, name: str = "plume-swarm",
                 estimate_every: int = 50, live_url: str | None = None, on_warning=None):
        rr = rerun()
        self.rr, self.world, self.live_url = rr, world, live_url
        self.failure: str | None = None
        """The first sink failure, if any (the recording then goes on as far as it can)."""
        self._warn = on_warning or (lambda msg: print(f"swarm: warning: {msg}", file=sys.stderr, flush=True))
        self.rec = rr.RecordingStream("plume-swarm", recording_id=name)
        if live_url:
            with self._guard():
                self.rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(live_url))
        if not live_url or self.failure:
            self.rec.save(str(path))
        self.every = estimate_every
        self.vmax = float(truth.max()) if truth is not None and truth.size else 1.0
        self._lines: list[np.ndarray] = []
        self._values: list[float] = []
        self._paths: dict[str, list] = {}
        self._buf: list[tuple] = []
        self._chunks = 0
        # beam values are line integrals: colour them against the longest in-plume chord
        self._beam_vmax = self.vmax * 2 * max(world.size_m)
        with self._guard():
            self._static(truth)

    @contextlib.contextmanager
    def _guard(self):
        """Run rerun calls; a failure is warned about once and otherwise ignored."""
        try:
            yield
        except Exception as exc:  # rerun raises RuntimeError, a closed socket OSError, ...
            if self.failure is None:
                self.failure = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                where = f"the live viewer at {self.live_url}" if self.live_url else "recording.rrd"
                self._warn(f"recording: {where} failed ({self.failure}); the mission and its run "
                           f"folder go on without it")

    def _voxel_boxes(self, flat_voxels: np.ndarray):
        nz, ny, nx = self.world.shape
        z, rem = np.divmod(flat_voxels, ny * nx)
        y, x = np.divmod(rem, nx)
        h = self.world.voxel_m
        return np.stack([x, y, z], axis=1) * h + h / 2, np.full((len(flat_voxels), 3), h / 2)

    def _static(self, truth) -> None:
        rr = self.rr
        self.rec.send_blueprint(blueprint())
        strip, at, labels = colour_bar(self.vmax)
        self.rec.log("legend/colour_scale", rr.Image(strip), static=True)
        self.rec.log("legend/ticks", rr.Points2D(at, labels=labels, radii=0.5, colors=[[0, 0, 0]],
                                                 show_labels=True), static=True)
        for t, colour in zip(MARKED_THRESHOLDS, _THRESHOLD_COLOURS):
            self.rec.log(f"metrics/threshold_{t}", rr.SeriesLines(colors=[colour], names=f"{t}", widths=1.0),
                         static=True)
        self.rec.log("metrics/plume_error", rr.SeriesLines(colors=[[30, 30, 30]], names="plume error",
                                                           widths=2.0), static=True)
        occ = np.flatnonzero(self.world.occupied.ravel())
        centres, half = self._voxel_boxes(occ)
        self.rec.log("world/obstacles", rr.Boxes3D(centers=centres, half_sizes=half,
                                                   colors=[120, 120, 120]), static=True)
        sx, sy, sz = self.world.size_m
        self.rec.log("world/area", rr.Boxes3D(centers=[[sx / 2, sy / 2, sz / 2]],
                                              half_sizes=[[sx / 2, sy / 2, sz / 2]],
                                              colors=[200, 200, 200]), static=True)
        self.rec.log("units", rr.TextDocument("\n".join(f"{k}: {v}" for k, v in UNITS.items())), static=True)
        if truth is not None:
            self._log_volume("plume/truth", truth, static=True)

    def _log_volume(self, entity: str, values: np.ndarray, static: bool = False) -> None:
        show = values > 0.05 * self.vmax
        centres, half = self._voxel_boxes(self.world.voxel_of_state[show])
        self.rec.log(entity, self.rr.Boxes3D(centers=centres, half_sizes=half * 0.9,
                                             colors=_colours(values[show], self.vmax),
                                             fill_mode="solid"), static=static)

    def beam(self, row: dict, estimate: np.ndarray) -> None:
        """Buffer one valid beam (a beams.csv row); every ``estimate_every`` beams send the
        buffered columns, all beams so far, the paths and the estimate."""
        g = (float(row["ugv_x"]), float(row["ugv_y"]), float(row["ugv_z"]))
        a = (float(row["uav_x"]), float(row["uav_y"]), float(row["uav_z"]))
        self._lines.append(np.array([g, a]))
        self._values.append(float(row["value"]))
        err = float(row["plume_error"]) if row["plume_error"] != "" else np.nan  # "": the truth is not known
        self._buf.append((int(row["beam"]), float(row["time_s"]), err,
                          row["ugv_id"], g, row["uav_id"], a))
        if int(row["beam"]) % self.every == 0:
            with self._guard():
                self._flush(estimate)

    def _flush(self, estimate) -> None:
        rr, rec = self.rr, self.rec
        if self._buf:
            beams = [b[0] for b in self._buf]
            times = [b[1] for b in self._buf]
            idx = [rr.TimeColumn("beam", sequence=beams), rr.TimeColumn("mission_time", duration=times)]
            rec.send_columns("metrics/plume_error", indexes=idx,
                             columns=rr.Scalars.columns(scalars=[b[2] for b in self._buf]))
            # each threshold as a line from the first beam to the latest
            ends = [rr.TimeColumn("beam", sequence=[beams[0], beams[-1]]),
                    rr.TimeColumn("mission_time", duration=[times[0], times[-1]])]
            for t in MARKED_THRESHOLDS:
                rec.send_columns(f"metrics/threshold_{t}", indexes=ends, columns=rr.Scalars.columns(scalars=[t, t]))
            per_vehicle: dict[str, list] = {}
            for b in self._buf:
                for vid, pos in ((b[3], b[4]), (b[5], b[6])):
                    per_vehicle.setdefault(vid, []).append((b[0], b[1], pos))
            for vid, pts in per_vehicle.items():
                if vid not in self._paths:  # its marker: label, size and colour, once
                    rec.log(f"vehicles/{vid}", rr.Points3D.from_fields(
                        labels=[vid], show_labels=True, radii=[0.45], colors=[self._vehicle_colour(vid)]), static=True)
                self._paths.setdefault(vid, []).extend(p[2] for p in pts)
                rec.send_columns(f"vehicles/{vid}",
                                 indexes=[rr.TimeColumn("beam", sequence=[p[0] for p in pts]),
                                          rr.TimeColumn("mission_time", duration=[p[1] for p in pts])],
                                 columns=rr.Points3D.columns(positions=[p[2] for p in pts]))
            last = self._buf[-1]
            rec.set_time("beam", sequence=last[0])
            rec.set_time("mission_time", duration=last[1])
            self._buf.clear()
        # new beams and path pieces go to one entity per update: O(beams) in all
        k = self._chunks
        self._chunks += 1
        for vid, path in self._paths.items():
            if len(path) > 1:
                rec.log(f"paths/{vid}/{k}", rr.LineStrips3D([path], colors=[self._vehicle_colour(vid)], radii=0.03))
                self._paths[vid] = path[-1:]
        if self._lines:
            vals = np.array(self._values)
            rec.log(f"beams/all/{k}", rr.LineStrips3D(self._lines, colors=_colours(vals, self._beam_vmax),
                                                      radii=0.02))
            self._lines, self._values = [], []
        self._log_volume("plume/estimate", np.asarray(estimate))

    @staticmethod
    def _vehicle_colour(vid: str) -> list[int]:
        return [230, 120, 30] if vid.startswith("ugv") else [240, 60, 200]

    def finish(self, estimate: np.ndarray, std: np.ndarray | None = None) -> None:
        """The last beams and estimate, and the estimate's standard deviation (voxels whose
        std exceeds 5 % of the plume's maximum, coloured on the same scale)."""
        with self._guard():
            self._flush(estimate)
            if std is not None:
                self._log_volume("plume/std", np.asarray(std))
                self.rec.send_blueprint(blueprint(with_std=True))
        with self._guard():
            # bounded: a live sink that never connects would otherwise hold the run's end
            self.rec.flush(timeout_sec=10.0)
        with self._guard():
            self.rec.disconnect()
