"""The run folder (thesis layout): config.yaml, messages.log, beams.csv, summary.json.

* ``config.yaml``: the resolved config (every default filled in);
* ``messages.log``: the run's log messages;
* ``beams.csv``: one row per valid beam, columns :data:`BEAM_COLUMNS`;
* ``summary.json``: final figures, written atomically at the end (also after Ctrl-C,
  with ``"interrupted": true``).
"""

from __future__ import annotations

import csv
import json
import logging
import os
import time
from pathlib import Path

from swarm.errors import InputError

BEAM_COLUMNS = ("beam", "time_s", "ugv_distance_m", "uav_distance_m", "value", "n_voxels",
                "beam_length_m", "plume_error", "pattern", "ugv_x", "ugv_y", "ugv_z",
                "uav_x", "uav_y", "uav_z", "ugv_id", "uav_id")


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

    def __init__(self, path: Path, config_yaml: str, logger_name: str = "swarm"):
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise InputError(f"--out {path}: exists and is not an empty folder")
        path.mkdir(parents=True, exist_ok=True)
        self.path = path
        (path / "config.yaml").write_text(config_yaml)
        self.log = logging.getLogger(f"{logger_name}.{path.name}")
        self.log.setLevel(logging.INFO)
        self.log.propagate = False
        self._handler = logging.FileHandler(path / "messages.log")
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.log.addHandler(self._handler)
        self._csv_file = open(path / "beams.csv", "w", newline="")
        self._csv = csv.DictWriter(self._csv_file, fieldnames=BEAM_COLUMNS)
        self._csv.writeheader()
        self._rows = 0

    def beam(self, row: dict) -> None:
        """Append one beam row."""
        self._csv.writerow(row)
        self._rows += 1
        if self._rows % 100 == 0:
            self._csv_file.flush()

    def finish(self, summary: dict) -> None:
        """Write summary.json atomically and close the files."""
        self._csv_file.close()
        tmp = self.path / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(tmp, self.path / "summary.json")
        self.log.info("summary written: %s", json.dumps(summary))
        self._handler.close()
        self.log.removeHandler(self._handler)
