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
* ``legend/colour_scale``: the colour bar that truth, estimate and std share (static);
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


_LUT = None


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


def _lut() -> np.ndarray:
    global _LUT
    if _LUT is None:
        matplotlib = require("matplotlib")

        _LUT = (np.asarray(matplotlib.colormaps["viridis"](np.linspace(0, 1, 256)))[:, :3] * 255).astype(np.uint8)
    return _LUT


def _colours(values: np.ndarray, vmax: float) -> np.ndarray:
    """Viridis RGB (uint8) for values in 0 .. vmax."""
    idx = np.clip(np.asarray(values, float) / (vmax or 1.0), 0, 1) * 255
    return _lut()[idx.astype(int)]


def colour_bar(vmax: float) -> np.ndarray:
    """An RGB image (uint8, rows x columns x 3) of the colour scale 0 .. ``vmax`` with its
    ticks: rerun has no colour bar of its own for 3-D views."""
    matplotlib = require("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # a bare Agg figure, not pyplot: no GUI backend in a simulator process
    fig = Figure(figsize=(1.6, 4.0), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.1, 0.05, 0.25, 0.85))
    fig.colorbar(matplotlib.cm.ScalarMappable(matplotlib.colors.Normalize(0, vmax), "viridis"), cax=ax)
    ax.set_title("concentration\n(ppm above\nbackground)", fontsize=8, loc="left")
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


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
    legend = rrb.Spatial2DView(name="colour scale", origin="/legend")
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
        self.rec.log("legend/colour_scale", rr.Image(colour_bar(self.vmax)), static=True)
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
