"""The run folder (thesis layout): config.yaml, messages.log, beams.csv, summary.json.

* ``config.yaml``: the resolved config (every default filled in);
* ``messages.log``: the run's log messages;
* ``beams.csv``: one row per valid beam, columns :data:`BEAM_COLUMNS` (the rows come from
  the run tally, ``swarm.tally``, the same for the fast simulator and the runtime);
* ``summary.json``: final figures, written atomically at the end (also after Ctrl-C,
  with ``"interrupted": true``);
* ``events.jsonl``: what happened to a runtime mission as it happened (the allocator's
  :class:`EventLog`: started, resumed, vehicles lost and back, swaps, take-overs, failed
  tasks); a restarted allocator appends to its predecessor's. Each agent's own events, if
  it had any, are in ``agents/<id>.events.jsonl``;
* ``recording.rrd``: the rerun recording (see ``swarm.recording``);
* ``estimate.npy``, ``truth.npy``: the final reconstruction and the ground truth as
  [z, y, x] grids (NaN in occupied voxels), for ``swarm report``.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import sys
import time
from pathlib import Path

from swarm.errors import InputError, require

BEAMS_NOTE = ("# units: value ppm·m (the TDLAS reading, ambient background included); "
              "plume_error unitless (NRMSE); time_s s (mission clock); distances, lengths and "
              "positions m (mission frame, ENU)")
"""beams.csv's first line (a ``#`` comment before the header): the units of its columns
(swarm.world). Read beams.csv with :func:`read_beams`."""
BEAM_COLUMNS = ("beam", "time_s", "ugv_distance_m", "uav_distance_m", "value", "n_voxels",
                "beam_length_m", "plume_error", "pattern", "ugv_x", "ugv_y", "ugv_z",
                "uav_x", "uav_y", "uav_z", "ugv_id", "uav_id")
TRUE_POSE_COLUMNS = ("true_ugv_x", "true_ugv_y", "true_ugv_z", "true_uav_x", "true_uav_y", "true_uav_z")
"""beams.csv's columns of the true beam ends, where a simulation gives the vehicles pose
errors (sim.gnss); ``ugv_x`` ... are then the reported poses, which the estimate uses."""


def csv_columns(cfg) -> tuple[str, ...]:
    """beams.csv's columns for a mission config: :data:`BEAM_COLUMNS`, then the error
    against the plume of the beam's moment when the plume moves (``plume_error_now``;
    ``plume_error`` is then against its mean over the mission so far), then the true poses
    when the simulation has pose errors (``cfg.pose_errors``)."""
    return BEAM_COLUMNS + (("plume_error_now",) if cfg.meander else ()) + \
        (TRUE_POSE_COLUMNS if cfg.pose_errors else ())


class EventLog:
    """Events, one JSON object a line: ``wall_s`` (Unix time, s), ``time_s`` (mission
    clock, s), ``event`` and its fields. Each line is flushed as written, so a crash keeps
    every event before it; the file is created at the first event and appended to after.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = None

    def write(self, event: str, time_s: float, **fields) -> None:
        if self._file is None:
            self._file = open(self.path, "a")
        self._file.write(json.dumps({"wall_s": round(time.time(), 3), "time_s": round(float(time_s), 3),
                                     "event": event, **fields}) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_events(path: Path, event: str | None = None) -> list[dict]:
    """The events in ``path`` (all, or those named ``event``), oldest first; none if the
    file does not exist."""
    path = Path(path)
    if not path.exists():
        return []
    events = [json.loads(line) for line in path.read_text().splitlines() if line]
    return [e for e in events if event is None or e["event"] == event]


def read_beams(path: Path) -> list[dict]:
    """The rows of a beams.csv (its ``#`` note skipped), as strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def default_run_dir(name: str, root: Path = Path("runs")) -> Path:
    """``runs/<YYYYmmdd-HHMMSS>-<name>``, with a numeric suffix if that exists."""
    base = root / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


class RunFolder:
    """Writes one run's folder; create it only once the input has been validated."""

    def __init__(self, path: Path, config_yaml: str | None, logger_name: str = "swarm",
                 resume: bool = False, columns: tuple[str, ...] = BEAM_COLUMNS):
        path = Path(path)
        if config_yaml is not None:
            RunFolder.prepare(path, config_yaml)
        self.rows_before: list[dict] = []
        """Rows already in beams.csv when a restarted allocator resumed the run."""
        if resume and (path / "beams.csv").exists():
            self.rows_before = read_beams(path / "beams.csv")
        self.path = path
        self.log = logging.getLogger(f"{logger_name}.{path.name}")
        self.log.setLevel(logging.INFO)
        self.log.propagate = False
        self._handler = logging.FileHandler(path / "messages.log")
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.log.addHandler(self._handler)
        appending = resume and (path / "beams.csv").exists()
        self._csv_file = open(path / "beams.csv", "a" if appending else "w", newline="")
        self._csv = csv.DictWriter(self._csv_file, fieldnames=columns)
        if not appending:
            self._csv_file.write(BEAMS_NOTE + "\n")
            self._csv.writeheader()
        self._rows = len(self.rows_before)
        self.resumed = resume
        self.events = EventLog(path / "events.jsonl")

    recorder = None

    def record(self, world, truth, name: str, live_url: str | None = None) -> None:
        """Also write ``recording.rrd`` (rerun) as the run goes (and stream to ``live_url``)."""
        from swarm.recording import Recorder

        path, k = self.path / "recording.rrd", 1
        while self.resumed and path.exists():  # a resumed run records into recording.2.rrd, ...
            k += 1
            path = self.path / f"recording.{k}.rrd"
        self.recorder = Recorder(path, world, truth, name, live_url=live_url, on_warning=self.warn)

    def warn(self, message: str) -> None:
        """In messages.log, and one line on stderr (a lost viewer, a config that will not map)."""
        self.log.warning(message)
        print(f"swarm: warning: {message}", file=sys.stderr, flush=True)

    @staticmethod
    def prepare(path: Path, config_yaml: str) -> None:
        """Create the folder with its config.yaml; refuse a folder that is not empty."""
        from swarm.recording import rerun

        rerun()  # a run records, and plans: fail before any file exists
        require("ortools")
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise InputError(f"--out {path}: exists and is not an empty folder")
        path.mkdir(parents=True, exist_ok=True)
        (path / "config.yaml").write_text(config_yaml)

    @classmethod
    def open_existing(cls, path: Path, resume: bool = False, columns: tuple[str, ...] = BEAM_COLUMNS) -> "RunFolder":
        """Write into a folder :meth:`prepare` made (another process's); ``resume``: keep
        the beams a previous allocator wrote and append to them."""
        return cls(path, None, resume=resume, columns=columns)

    def beam(self, row: dict, estimate=None) -> None:
        """Append one beam row (and log it, with the current estimate, to the recording)."""
        if self.recorder is not None and estimate is not None:
            self.recorder.beam(row, estimate)
        self._csv.writerow(row)
        self._rows += 1
        self._csv_file.flush()  # a crash or kill loses no written beam

    def save_estimate(self, world, x_state, truth_state=None, std_state=None) -> None:
        """``estimate.npy`` (and ``truth.npy``, ``std.npy``: the estimate's posterior
        standard deviation): [z, y, x] grids, NaN in occupied voxels."""
        import numpy as np

        if self.recorder is not None:
            self.recorder.finish(x_state, std_state)
            self.recorder = None
        for name, values in (("estimate", x_state), ("truth", truth_state), ("std", std_state)):
            if values is None:
                continue
            grid = np.full(world.occupied.size, np.nan)
            grid[world.voxel_of_state] = values
            tmp = self.path / f"{name}.tmp.npy"
            np.save(tmp, grid.reshape(world.shape))
            os.replace(tmp, self.path / f"{name}.npy")

    def finish(self, summary: dict) -> None:
        """Write summary.json atomically and close the files."""
        self._csv_file.close()
        self.events.close()
        tmp = self.path / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(tmp, self.path / "summary.json")
        self.log.info("summary written: %s", json.dumps(summary))
        self._handler.close()
        self.log.removeHandler(self._handler)
