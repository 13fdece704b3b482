"""Configuration: YAML -> validated, typed models; dotted ``--set`` overrides.

Every key has a default, so a config file names only what differs. Unknown keys, wrong
types and out-of-range values raise :class:`swarm.errors.InputError` with the dotted key and
what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from swarm.errors import InputError
from swarm.plan.patterns import PatternSpec

MAPS = ("M0-0", "M1-1", "M0-2", "M2-0", "M2-2")
LEAK_PLUMES = ("leak_unstable", "leak_neutral", "leak_stable")
"""The Gaussian leak plumes (sim/leaks.py): the plumes whose wind can meander."""
PLUMES = ("centred", "side", "double", "layered", "layered_double") + LEAK_PLUMES
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
"""The shipped configs: the repository's configs/, which the package carries as swarm/configs
(a link in the source tree, package data in a wheel), so that an installed ``swarm`` finds
them without the repository."""
SCENARIO_DIR = CONFIG_DIR / "scenarios"

PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PosInt = Annotated[int, Field(gt=0)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class WindConfig(_Strict):
    """The wind of the Gaussian leak plumes (sim/leaks.py): its direction meanders."""

    meander_deg: Annotated[float, Field(ge=0, le=90, allow_inf_nan=False)] = 0.0
    """Amplitude of the wind direction's drift about the leak's mean direction, degrees (0:
    a steady plume)."""
    meander_period_s: PosFloat = 600.0
    """Period of the drift, s (mission clock)."""


class ScenarioConfig(_Strict):
    map: str = "M0-0"
    """A thesis map name (M0-0 ... M2-2) or a path to a .png map."""
    plume: str | None = "centred"
    """A plume name (the thesis' five or a leak, see PLUMES) or a path to a .npy plume; null
    for none (a field mission: only the simulated sensor, the fast simulator and the scoring
    need one)."""
    dir: str | None = None
    """Folder holding maps/ and plumes/; default: the shipped configs/scenarios."""
    peak_ppm: PosFloat = 1000.0
    """Concentration of the stored plume's peak, ppm above the ambient background: the
    stored plumes are unitless with peak 1 (docs/method.md §2); the truth is this times them."""
    wind: WindConfig = WindConfig()
    """Only the leak plumes meander (checked in swarm.build.build)."""

    @field_validator("map")
    @classmethod
    def _map(cls, v: str) -> str:
        if v not in MAPS and not v.endswith(".png"):
            raise ValueError(f"expected one of {', '.join(MAPS)} or a path to a .png map")
        return v

    @field_validator("plume")
    @classmethod
    def _plume(cls, v: str | None) -> str | None:
        if v is not None and v not in PLUMES and not v.endswith(".npy"):
            raise ValueError(f"expected one of {', '.join(PLUMES)} or a path to a .npy plume")
        return v

    def map_path(self) -> Path:
        base = Path(self.dir) if self.dir else SCENARIO_DIR
        return Path(self.map) if self.map.endswith(".png") else base / "maps" / f"{self.map}.png"

    def plume_path(self) -> Path | None:
        if self.plume is None:
            return None
        base = Path(self.dir) if self.dir else SCENARIO_DIR
        return Path(self.plume) if self.plume.endswith(".npy") else base / "plumes" / f"{self.plume}.npy"


class WorldConfig(_Strict):
    size_m: tuple[PosFloat, PosFloat, PosFloat] = (20.0, 20.0, 10.0)
    """Area extent x, y, z in metres."""
    voxel_m: PosFloat = 1.0
    """Voxel edge, metres. Above 6000 voxels (0.5 m in the thesis area: 31 844) the
    covariances work in aggregates of 1 m cubes or coarser (swarm.estimate.aggregation_basis)."""
    uav_min_layer: Annotated[int, Field(ge=1)] = 1
    """Lowest voxel layer the drone may use (safe altitude)."""


class ReconstructionConfig(_Strict):
    method: Literal["tikhonov", "smooth"] = "smooth"
    """tikhonov: the thesis' r I regularised least squares (LSQR); smooth: non-negative,
    smoothness prior, lambda by marginal likelihood (swarm.estimate.SmoothReconstruction)."""
    weighted: bool = True
    """smooth: scale the prior by a first estimate (two-pass amplitude-weighted prior)."""
    length_m: PosFloat = 4.0
    """smooth: prior correlation length, metres."""
    r: PosFloat = 1.0
    traversal: Literal["bresenham", "exact"] = "exact"
    """The beam model (swarm.beams): exact chord lengths, or the thesis' Bresenham lines
    (pinned in its configs). With sweeps, neighbouring readings differ by less than a voxel,
    and Bresenham's one-voxel steps turn that into model error."""
    atol: PosFloat = 1e-6
    btol: PosFloat = 1e-6
    iter_lim: PosInt = 2000


SENSOR_SPECS = ("ideal", "rlgd100", "ici", "u10")
"""``sensor.spec`` names; the datasheet figures of each live in swarm.sensors.SPECS."""


class SensorConfig(_Strict):
    """The TDLAS: the beam model, its specification (simulated) and the ambient background."""

    max_range_m: PosFloat = 100.0
    noise_std: NonNegFloat = 0.0
    """Additive Gaussian noise on each reading, ppm·m, on top of the specification's own
    noise floor (spec ideal: the only noise)."""
    noise_rel: NonNegFloat = 0.0
    """Simulation only: more additive Gaussian noise, as a fraction of the scenario's median
    beam value (swarm.build.median_beam_ppm_m), so that one study setting means the same on
    every plume; build() adds it to noise_std, in ppm·m (summary.json: ``noise_std``)."""
    spec: Literal["ideal", "rlgd100", "ici", "u10"] = "ideal"
    """The device's datasheet (swarm.sensors.SPECS): ideal (no error but noise_std),
    rlgd100, ici or u10. The reconstruction's noise level follows from it."""
    background_ppm: NonNegFloat = 1.9
    """Ambient methane, ppm (the atmosphere's, about 1.9): every reading carries
    background x beam length, ppm·m."""
    background: Literal["known", "estimate"] = "known"
    """How the reconstruction removes the background: ``known`` subtracts background_ppm x
    beam length; ``estimate`` treats the background as one more unknown."""
    track_rate_dps: PosFloat = 60.0
    """With sweeps: the fastest the rover's pan-tilt unit turns the laser to follow the
    drone, degrees per second; a sweep reading whose line of sight turns faster is lost
    (``lost_track``). 60 deg/s is an assumption: compact pan-tilt units are specified from
    about 50 to several hundred deg/s."""

    @property
    def beam_range_m(self) -> float:
        """The longest beam: ``max_range_m``, or the device's distance if that is shorter, m."""
        from swarm.sensors import SPECS

        return min(self.max_range_m, SPECS[self.spec].max_range_m)
    model: Literal["matched", "exact"] = "matched"
    """matched: readings use the reconstruction's own beam model (as the thesis simulated);
    exact: readings are exact chord-length integrals of the true plume."""


class CostConfig(_Strict):
    c: NonNegFloat = 3000.0
    d: NonNegFloat = 0.2
    m: NonNegFloat = 2.0
    v: NonNegFloat = 0.0
    concentration_ppm: PosFloat = 1000.0
    """The heuristic's C_i is the estimate in units of this, ppm: the thesis tuned c, d, m
    on plumes of peak 1; 1000 ppm is its spheres' peak at the default scenario.peak_ppm."""


class StrategyConfig(_Strict):
    kind: Literal["random", "pattern", "best_beam", "n_best", "info"] = "info"
    patterns: list[str] = ["hourglass_9_4_4"]
    n: PosInt = 4
    """Beams per decision for info and n_best (the thesis' n-best: 10, pinned in
    configs/sim/n_best.yaml)."""
    layer: int | None = None
    """Drone layer for best_beam / n_best; default the top layer."""
    ordering: Literal["pair", "ugv", "uav"] = "pair"
    sweep: bool = True
    """Read during the drone's flight, not only at its goal: while its rover stands at the
    task's cell, the laser tracks the drone and every sweep window gives one more beam
    (swarm.sensors.sweep_window_s); the info planner scores the whole fan."""
    search: bool = False
    """info: until a reading shows gas, buy the most volume no beam has crossed per second
    (an empty reading of non-negative gas clears every cell it crosses), then the
    A-optimal gain (swarm.plan.info). Off by default: a free swarm's rover then takes
    other drones (docs/results.md)."""
    coarse_start: bool = False
    """info: plan for the plume's coarse shape first (aggregates of 2 m cubes at 1 m voxels)
    until the readings number those aggregates, then for its detail (swarm.plan.info)."""

    @field_validator("patterns")
    @classmethod
    def _patterns(cls, v: list[str]) -> list[str]:
        if not v:
            raise ValueError("expected at least one pattern name")
        for name in v:
            PatternSpec.parse(name)
        return v


GNSS_KINDS = ("none", "rtk", "standard")
"""``ugv.gnss`` / ``uav.gnss`` names; their figures live in sim.gnss.GNSS."""


class UGVConfig(_Strict):
    speed_mps: PosFloat = 1.0
    accel_mps2: PosFloat = 0.5
    turn_rate_dps: PosFloat = 60.0
    gnss: Literal["none", "rtk", "standard"] = "none"
    """The rover's position fix (sim.gnss): none (exact), rtk (2 cm), standard (1.5 m
    horizontal, correlated over minutes). Simulated: the reading is taken along the true
    line and reported at the poses with this error. In the field (runtime.sensor: device)
    nothing is added: the poses are the vehicles' own, and this key records what they carry."""


class UAVConfig(_Strict):
    speed_mps: PosFloat = 2.0
    accel_mps2: PosFloat = 1.0
    yaw_rate_dps: PosFloat = 60.0
    flight_time_s: PosFloat | None = 1080.0
    """Battery flight-time budget; null for unlimited."""
    reserve_s: NonNegFloat = 120.0
    """Flight time kept in reserve for the way home."""
    swap_s: NonNegFloat = 120.0
    """Time on the ground to swap a battery."""
    gnss: Literal["none", "rtk", "standard"] = "none"
    """The drone's position fix, as ugv.gnss (standard: also 3 m vertical)."""
    hover_jitter_m: NonNegFloat = 0.0
    """Simulated: std per axis of the drone's true wander about the point it holds, m
    (correlated over seconds, sim.gnss.JITTER_TAU_S)."""


class TimeConfig(_Strict):
    model: Literal["thesis", "kinematic"] = "kinematic"
    dwell_s: NonNegFloat | None = None
    """Time from both vehicles' arrival to the reading; default 0 (thesis) or 1 s (kinematic)."""
    arrival_m: NonNegFloat | None = None
    """A vehicle has arrived within this distance of its goal (thesis: 1 m); default 0
    (thesis time model: vehicles reach their goals exactly) or 1 m (kinematic)."""

    @model_validator(mode="after")
    def _defaults(self) -> "TimeConfig":
        thesis = self.model == "thesis"
        if self.dwell_s is None:
            object.__setattr__(self, "dwell_s", 0.0 if thesis else 1.0)
        if self.arrival_m is None:
            object.__setattr__(self, "arrival_m", 0.0 if thesis else 1.0)
        return self


class SwarmConfig(_Strict):
    """How many vehicles, and how beams are shared among them."""

    mode: Literal["pairs", "sections", "free"] = "pairs"
    ugvs: PosInt = 1
    uavs: PosInt = 1
    ugv_starts_m: list[tuple[float, float]] | None = None
    """Rover start positions (x, y); default: spread over the largest region of free ground
    (never a pocket obstacles wall in), the first in the south-west corner and each next one
    the free cell (of every other cell) farthest from those before it. Drone j launches below
    the hover point above start cell j."""

    @model_validator(mode="after")
    def _pairs(self) -> "SwarmConfig":
        if self.mode != "free" and self.ugvs != self.uavs:
            raise ValueError(f"mode {self.mode} pairs rovers with drones: expected as many "
                             f"uavs as ugvs ({self.ugvs}), got {self.uavs}")
        return self


class RuntimeConfig(_Strict):
    """The distributed runtime (``swarm run`` / ``swarm agent``)."""

    speedup: PosFloat = 20.0
    """Simulated drivers and the mission clock run this many times faster than real time."""
    state_rate_hz: PosFloat = 10.0
    """Vehicle state publications per second (wall clock)."""
    estimate_period_s: NonNegFloat = 5.0
    """The allocator publishes the estimate at most this often (wall seconds), and at the end;
    0: after every beam."""
    startup_timeout_s: PosFloat = 30.0
    """How long the allocator waits for every agent to come alive (wall clock)."""
    task_timeout_s: PosFloat = 600.0
    """Mission-clock seconds after which an unfinished task is given up."""
    driver: Literal["simulated", "mavlink"] = "simulated"
    """Vehicle drivers: the kinematic simulation, or MAVLink autopilots over UDP (drone j is
    autopilot instance j, rover i instance uavs + i, listening on 14540 + instance)."""
    emulate: bool = True
    """`swarm run` starts the emulators of what is not simulated: with driver mavlink one PX4
    emulator (sim/autopilot) per vehicle, with sensor device one TDLAS emulator
    (sim/tdlas_device) per rover."""
    link_timeout_s: PosFloat = 3.0
    """With driver mavlink: wall seconds without an autopilot HEARTBEAT after which the
    vehicle is reported unavailable and its tasks are reassigned (MAVSDK's default is 3 s)."""
    sensor: Literal["simulated", "device"] = "simulated"
    """The sensor agents' TDLAS: simulated from the config's plume (sim/tdlas), or a device
    read through agents/drivers/tdlas over ``tdlas_link``."""
    tdlas_link: str = "serial:/dev/ttyUSB0:115200"
    """With sensor device: the device's link, ``serial:DEVICE[:BAUD]``, ``tcp:HOST:PORT`` (the
    driver connects) or ``udp:HOST:PORT`` (the driver listens); ``swarm agent sensor
    --tdlas LINK`` overrides it on one rover. `swarm run` with emulate gives each rover's
    emulator a TCP port of its own instead."""
    tdlas_parser: str = "plume-swarm"
    """With sensor device: the line format's parser (swarm.tdlas_line.PARSERS)."""
    tdlas_timeout_s: PosFloat = 2.0
    """With sensor device: wall seconds without a valid line (or with only saturated ones)
    after which the device is failed: its rover is reported unavailable and its tasks are
    reassigned, until the device reads again."""

    @field_validator("tdlas_parser")
    @classmethod
    def _parser(cls, v: str) -> str:
        from swarm.tdlas_line import PARSERS

        if v not in PARSERS:
            raise ValueError(f"expected one of {', '.join(PARSERS)}")
        return v


class MissionConfig(_Strict):
    """One mission, for every way it runs: the fast simulator, the runtime on one machine,
    and the agents of a field mission, which all load the same file."""

    name: str = "sim"
    seed: int = 1
    beams: PosInt = 6000
    max_mission_time_s: PosFloat | None = None
    """End the mission once the mission clock passes this, s, even with beams left (not as
    interrupted): crews plan by battery cycles. Whichever of it and ``beams`` comes first
    ends the run."""
    scenario: ScenarioConfig = ScenarioConfig()
    world: WorldConfig = WorldConfig()
    reconstruction: ReconstructionConfig = ReconstructionConfig()
    sensor: SensorConfig = SensorConfig()
    cost: CostConfig = CostConfig()
    strategy: StrategyConfig = StrategyConfig()
    ugv: UGVConfig = UGVConfig()
    uav: UAVConfig = UAVConfig()
    time: TimeConfig = TimeConfig()
    swarm: SwarmConfig = SwarmConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @property
    def meander(self) -> bool:
        """Whether the simulated plume moves (``scenario.wind.meander_deg`` > 0)."""
        return self.scenario.wind.meander_deg > 0

    @property
    def pose_errors(self) -> bool:
        """Whether the simulation gives the vehicles pose errors (sim.gnss): GNSS other
        than none, or hover jitter."""
        return self.ugv.gnss != "none" or self.uav.gnss != "none" or self.uav.hover_jitter_m > 0

    @property
    def warnings(self) -> list[str]:
        """What a run with this config should be told before it starts (one line each)."""
        standard = [k for k, v in (("ugv.gnss", self.ugv.gnss), ("uav.gnss", self.uav.gnss)) if v == "standard"]
        if not standard:
            return []
        return [f"{' and '.join(standard)} standard: positions about 1.5 m off (the drone's 3 m vertically) "
                f"against {self.world.voxel_m:g} m voxels; no method mapped under them in the 28-scenario "
                "study (error 0.76-1.14 after an hour, docs/results.md); use RTK fixes"]

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        import re

        if not re.match(r"^[A-Za-z0-9_-]{1,64}$", v):
            raise ValueError("expected 1-64 letters, digits, '_' or '-' (it names the mission's keys)")
        return v


def parse_override(item: str) -> tuple[str, Any]:
    """``key.sub=value`` as its dotted key and its value, parsed as a YAML scalar or list."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise InputError(f"--set {item!r}: expected KEY=VALUE, e.g. scenario.map=M1-1")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (:func:`parse_override`)."""
    for item in overrides:
        key, value = parse_override(item)
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise InputError(f"--set {key}: {part!r} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return data


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The keys the section at ``loc`` of ``model`` accepts ([] if it is no section)."""
    for part in loc:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        sub = getattr(field, "annotation", None) if field else None
        if not (isinstance(sub, type) and issubclass(sub, BaseModel)):
            return []
        model = sub
    return list(model.model_fields)


def _nearest(key: str, options: list[str]) -> str | None:
    """The accepted key a misspelt ``key`` most likely meant: a close spelling, else the one
    key that starts with it (``speed`` -> ``speed_mps``)."""
    import difflib

    close = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    if close:
        return close[0]
    starting = [o for o in options if o.startswith(key)]
    return starting[0] if len(starting) == 1 else None


def validate(model: type[BaseModel], data: dict[str, Any], source: str,
             blame: dict[str, str] | None = None) -> BaseModel:
    """Validate a dict into ``model``; the first problem becomes a one-line InputError.

    ``blame`` maps dotted keys to where their value came from (``--set beam=300``); a
    problem in such a key (or under it) names that instead of ``source``."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errs = exc.errors()
        e = errs[0]
        key = _loc(e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
            loc = tuple(e["loc"])
            near = _nearest(str(loc[-1]), _fields_at(model, loc[:-1])) if loc else None
            if near:
                msg += f" (did you mean {'.'.join([*map(str, loc[:-1]), near])}?)"
        for k, origin in (blame or {}).items():
            if key == k or key.startswith(k + ".") or key.startswith(k + "["):
                source = origin
                break
        more = f" (and {len(errs) - 1} more problem(s))" if len(errs) > 1 else ""
        got = "" if e["type"] in ("extra_forbidden", "missing") else f", got {e.get('input')!r}"
        raise InputError(f"{source}: {key}: {msg}{got}{more}") from None


SHIPPED_FOLDERS = ("sim", "missions", "deploy", "studies")


def config_path(path: Path | str) -> Path:
    """The file a config argument names: the path itself where it exists; otherwise a shipped
    config, named as in the repository (``configs/sim/random.yaml``) or by its name alone
    (``random`` or ``random.yaml``, looked up in configs/sim, missions, deploy and studies in
    that order). A name that matches nothing comes back unchanged (to be reported missing)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    if len(p.parts) > 1 and p.parts[0] == "configs":
        candidates = [CONFIG_DIR.joinpath(*p.parts[1:])]
    elif len(p.parts) == 1:
        candidates = [CONFIG_DIR / folder / f"{p.name.removesuffix('.yaml')}.yaml" for folder in SHIPPED_FOLDERS]
    else:
        candidates = []
    return next((c for c in candidates if c.is_file()), p)


def load_yaml(path: Path) -> dict[str, Any]:
    """A config file's top-level mapping; ``path`` as :func:`config_path` resolves it."""
    path = config_path(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise InputError(f"config {path}: file not found") from None
    except OSError as exc:
        raise InputError(f"config {path}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise InputError(f"config {path}:{where}: not valid YAML") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(f"config {path}: expected a mapping of keys at the top level")
    return data


def load_mission_config(path: Path | None, overrides: list[str] = ()) -> MissionConfig:
    """Read a mission config file (a path or a shipped config's name; or the defaults) and
    apply ``--set`` overrides."""
    path = config_path(path) if path is not None else None
    data = load_yaml(path) if path is not None else {}
    data = apply_overrides(data, list(overrides))
    blame = {item.partition("=")[0].strip(): f"--set {item}" for item in overrides}
    return validate(MissionConfig, data, f"config {path}" if path else "config", blame)


def dump(cfg: BaseModel) -> str:
    """The resolved config as YAML."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
