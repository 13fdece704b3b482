"""Every shipped config gives the same beams.csv, byte for byte, as when it was recorded.

Each case runs ``swarm sim CONFIG --set beams=N [--set ...]`` (in this process, through
``swarm.cli.main``) and compares the sha256 of its beams.csv with ``checksums.json`` next to
this file. beams.csv holds no wall-clock figure (summary.json's ``wall_time_s`` is the only
one), so the whole file is hashed.

The last bits of a float depend on the CPU: numpy's vectorised transcendental functions
(AVX-512 against AVX2 code paths) round differently, and one flipped comparison changes a
whole plan. So each case keeps one checksum per numeric platform (:func:`numeric_platform`),
and a platform with no recorded checksums skips, saying how to record them.

The cases are every config in ``configs/sim/`` and ``configs/missions/``, the field example
(run with a plume, which the field mission itself does not name), and a few variants that
reach what the shipped configs do not: sections, battery swaps (planned, early, and the
drones' own rule) and a free swarm in which idle drones take over tasks.

Re-record after a change that is meant to change results (a new default method, say)::

    .venv/bin/python tests/test_checksums.py --record            # every case
    .venv/bin/python tests/test_checksums.py --record sim/random  # some cases
    .venv/bin/python tests/test_checksums.py --add configs/sim/new.yaml --beams 60

``--record`` prints which checksums changed; commit ``tests/checksums.json`` with the change
that explains them. It records this machine's platform; a changed checksum drops the other
platforms' (they are stale), a first one on this platform keeps them.

An AVX-512 machine can also record the AVX2 checksums: numpy then dispatches its AVX2 code
and OpenBLAS its Zen (Haswell) kernels, and the AVX2 checksums recorded on an AMD EPYC
reproduced this way on an Intel Xeon, all 20::

    NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" OPENBLAS_CORETYPE=Zen \
        .venv/bin/python tests/test_checksums.py --record

The emulation is not exact everywhere: the AVX2 sum of ``sim/info+free`` it recorded (e9b1828)
failed on an AMD EPYC, which recorded its own. Check an emulated sum on a real AVX2 machine
before relying on it.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import platform
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHECKSUMS = Path(__file__).with_name("checksums.json")
SHIPPED = ("configs/sim", "configs/missions")


def _cases() -> dict:
    return json.loads(CHECKSUMS.read_text())


def numeric_platform() -> str:
    """The CPU family and vector unit that decide how numpy rounds, e.g. ``x86_64-avx2``."""
    from numpy._core._multiarray_umath import __cpu_features__ as cpu

    simd = "avx512" if cpu.get("AVX512_SKX") else "avx2" if cpu.get("AVX2") else "base"
    return f"{platform.machine()}-{simd}"


def beams_sha256(case: dict) -> str:
    """Run one case through ``swarm sim`` and hash its beams.csv."""
    from swarm.cli import main

    sets = [f"beams={case['beams']}", *case.get("set", [])]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        argv = ["sim", str(REPO / case["config"]), "-q", "--out", str(out)]
        argv += [a for s in sets for a in ("--set", s)]
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        assert code == 0, f"swarm sim {' '.join(argv[1:])}: exit code {code}"
        return hashlib.sha256((out / "beams.csv").read_bytes()).hexdigest()


def test_every_shipped_config_has_a_checksum():
    shipped = {str(p.relative_to(REPO)) for d in SHIPPED for p in (REPO / d).glob("*.yaml")}
    recorded = {c["config"] for c in _cases().values() if not c.get("set")}
    missing = sorted(shipped - recorded)
    assert not missing, (f"no checksum for {', '.join(missing)}: record it with "
                         f"python tests/test_checksums.py --add CONFIG --beams N")
    assert all((REPO / c["config"]).exists() for c in _cases().values())


@pytest.mark.parametrize("name", sorted(_cases()))
def test_beams_csv_is_unchanged(name):
    case = _cases()[name]
    here = numeric_platform()
    if here not in case["sha256"]:
        pytest.skip(f"no checksum recorded on {here} (recorded: {', '.join(case['sha256'])}); "
                    f"record one: python tests/test_checksums.py --record {name}")
    assert beams_sha256(case) == case["sha256"][here], (
        f"{name}: beams.csv differs from the recorded one (swarm sim {case['config']} "
        f"--set beams={case['beams']} {' '.join('--set ' + s for s in case.get('set', []))}); "
        f"on {here}; if the change is meant, re-record: python tests/test_checksums.py "
        f"--record {name} (on each platform recorded)")


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Record the beams.csv checksums of tests/test_checksums.py.")
    ap.add_argument("--record", nargs="*", metavar="NAME", help="re-record these cases (default: all)")
    ap.add_argument("--add", metavar="CONFIG", help="add a case for this config (path from the repository root)")
    ap.add_argument("--beams", type=int, default=60, help="with --add: beams to run (default 60)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="with --add: overrides")
    ap.add_argument("--name", help="with --add: case name (default <folder>/<config stem>)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    cases = _cases() if CHECKSUMS.exists() else {}
    if args.add:
        name = args.name or f"{Path(args.add).parent.name}/{Path(args.add).stem}"
        cases[name] = {"config": args.add, "beams": args.beams, "set": args.set, "sha256": {}}
        todo = [name]
    elif args.record is not None:
        todo = args.record or sorted(cases)
    else:
        ap.error("expected --record [NAME ...] or --add CONFIG")
    here = numeric_platform()
    for name in todo:
        if name not in cases:
            ap.error(f"no case {name!r}; cases: {', '.join(sorted(cases))}")
        sums = cases[name]["sha256"]
        old, new = sums.get(here, ""), beams_sha256(cases[name])
        if old and new != old:
            sums.clear()        # a meant change: the other platforms' sums are stale too
        sums[here] = new
        said = "unchanged" if new == old else f"CHANGED {old[:12]} -> {new[:12]}" if old else "recorded"
        print(f"{name} on {here}: {said}")
    CHECKSUMS.write_text(json.dumps(dict(sorted(cases.items())), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
