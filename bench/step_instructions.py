"""The ECU step cost in instructions: a figure a slow or shared machine does not move.

`ecu bench` times the step in microseconds, and on these shared 2-core machines that
figure moves with the host: one session's machine ran 4-6x slower than usual all day
(docs/ecu.md, step-cost row). Valgrind's cachegrind counts the instructions the CPU
executes instead, which is the same on a busy or a slow machine for the same code and
inputs. This records the ECU inputs of ``load_reversals`` in closed loop (as `ecu bench`
does), then runs two fresh Python processes under cachegrind. Both replay the inputs
into a fresh observer ECU once, to warm every cache. Then the first replays them again
into another fresh ECU and the second builds the ECU without stepping it. The
difference over the number of steps is the mean warm step's instructions. The same
replay is timed without valgrind, which gives this machine's instructions per
microsecond: the figure that turns the count back into time.

    .venv/bin/python bench/step_instructions.py [--json]

About 4 min on a usual machine (the two processes import numpy, scipy, numba and filterpy
under valgrind, after a third has compiled the ECU's kernels for valgrind's CPU). Needs
valgrind (Debian's package). Deterministic to a few instructions a step: the processes
run with PYTHONHASHSEED=0 and one BLAS thread (two runs of the build-only process, by hand
on 400 recorded steps, counted 5,602,584,268 and 5,602,590,602).
``--json`` prints one JSON object as the last line: ``scenario``, ``steps``,
``instructions_per_step`` (mean, warm), ``wall_us_per_step`` (mean of the same replay on
this machine, median of 3), ``instructions_per_us`` (their ratio: this machine's speed on
this code).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# one BLAS thread, as `ecu run` and `hil bench`: OpenBLAS's idle threads spin, and under
# valgrind their spinning is counted (measured: ~3e9 instructions a process, and the
# two processes' difference came out negative)
_ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_CHILD = (
    "import pickle, sys\n"
    "from ecu.commands.bench import replay\n"
    "from hil.closed_loop import build_ecu\n"
    "with open(sys.argv[1], 'rb') as f:\n"
    "    recorded = pickle.load(f)\n"
    "replay(recorded)\n"
    "if sys.argv[2] == 'step':\n"
    "    replay(recorded)\n"
    "else:\n"
    "    build_ecu('observer')\n"
)


def _env(numba_cache: Path) -> dict[str, str]:
    return dict(
        os.environ,
        PYTHONPATH=str(REPO),
        PYTHONHASHSEED="0",
        NUMBA_CACHE_DIR=str(numba_cache),
        **_ONE_THREAD,
    )


def _compile(numba_cache: Path) -> None:
    """Compile the ECU's kernels under valgrind into ``numba_cache``, uncounted.

    Valgrind's CPU is not the host's, so numba's cache from a plain run does not apply
    there: without this, whichever counted process came first would compile (some 10^8
    instructions) and the other load its result, and their difference would be that."""
    subprocess.run(
        ["valgrind", "--tool=none", sys.executable, "-c", "import ecu.kalman"],
        cwd=tempfile.gettempdir(),
        env=_env(numba_cache),
        capture_output=True,
        check=True,
    )


def _instructions(inputs: Path, mode: str, out: Path, numba_cache: Path) -> int:
    """Instructions cachegrind counted in one child process (``mode``: step or build)."""
    env = _env(numba_cache)
    subprocess.run(
        [
            "valgrind",
            "--tool=cachegrind",
            "--cache-sim=no",
            f"--cachegrind-out-file={out}",
            sys.executable,
            "-c",
            _CHILD,
            str(inputs),
            mode,
        ],
        cwd=tempfile.gettempdir(),
        env=env,
        capture_output=True,
        check=True,
    )
    summary = re.search(r"^summary:\s+(\d+)", out.read_text(encoding="utf-8"), re.M)
    if summary is None:
        raise RuntimeError(f"no summary line in {out}")
    return int(summary.group(1))


def measure(scenario: str = "load_reversals") -> dict[str, object]:
    """Instructions per warm ECU step, and this machine's speed on the same replay."""
    from ecu.commands.bench import record_inputs, replay

    if shutil.which("valgrind") is None:
        raise SystemExit("step_instructions: valgrind not found (apt-get install valgrind)")
    recorded = record_inputs(scenario)
    replay(recorded)  # warm, as in the children
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        replay(recorded)
        walls.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "inputs.pickle"
        inputs.write_bytes(pickle.dumps(recorded))
        numba_cache = Path(tmp) / "numba"
        _compile(numba_cache)
        with ThreadPoolExecutor(2) as pool:  # the two processes side by side
            jobs = [
                pool.submit(_instructions, inputs, mode, Path(tmp) / f"{mode}.out", numba_cache)
                for mode in ("step", "build")
            ]
            stepped, built = (job.result() for job in jobs)
    per_step = (stepped - built) / len(recorded)
    wall_us = 1e6 * statistics.median(walls) / len(recorded)
    return {
        "scenario": scenario,
        "steps": len(recorded),
        "instructions_per_step": round(per_step),
        "wall_us_per_step": round(wall_us, 1),
        "instructions_per_us": round(per_step / wall_us, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="load_reversals", help="scenario to record inputs from")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    os.environ.update(_ONE_THREAD)  # before numpy is imported here, for the timed replay
    r = measure(args.scenario)
    print(
        f"ECU step over {r['steps']} steps ({r['scenario']}, warm, mean): "
        f"{r['instructions_per_step']:,} instructions; the same replay here "
        f"{r['wall_us_per_step']} us a step, {r['instructions_per_us']} instructions/us"
    )
    if args.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
