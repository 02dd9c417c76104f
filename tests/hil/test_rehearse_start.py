"""`hil rehearse`'s start-up allowance: a node that never prints its ready line."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.rehearse import OUTPUT_FILES, Node, folder_lock, prepare_out, publish
from plant_sim.errors import OutputError

REPO = Path(__file__).resolve().parents[2]


def test_a_node_that_never_gets_ready_fails_with_the_allowance_named() -> None:
    node = Node("ecu", [sys.executable, "-c", "import time; time.sleep(60)"])
    started = time.monotonic()
    try:
        with pytest.raises(
            RuntimeError, match=r"ecu not ready within 0\.5 s \(still starting: .* --ready-timeout"
        ):
            node.wait_ready(0.5)
        assert time.monotonic() - started < 30.0  # it waited its allowance, not the child
    finally:
        node.kill()


def test_a_node_that_prints_ready_is_ready() -> None:
    node = Node("plant", [sys.executable, "-c", "print('plant: ready on test', flush=True)"])
    try:
        assert node.wait_ready(60.0) == "plant: ready on test"
    finally:
        node.stop()


@pytest.mark.parametrize("value", ["0", "-3", "nan", "inf", "soon"])
def test_the_ready_timeout_must_be_a_positive_number_of_seconds(value: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "rehearse", "--ready-timeout-s", value],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert (
        proc.stderr.strip()
        .splitlines()[-1]
        .startswith("hil rehearse: error: argument --ready-timeout-s:")
    )
    assert repr(value) in proc.stderr


def test_a_node_that_dies_at_start_up_is_named_at_once_with_its_own_error(
    tmp_path: Path,
) -> None:
    log = tmp_path / "plant.log"
    code = "import sys; print('plant-sim: error: no bundled scenario named nope', file=sys.stderr)"
    node = Node("plant", [sys.executable, "-c", code + "; sys.exit(2)"], log)
    started = time.monotonic()
    try:
        with pytest.raises(RuntimeError) as err:
            node.wait_ready(120.0)
        assert time.monotonic() - started < 30.0  # not the 120 s allowance
    finally:
        node.stop()
    assert str(err.value) == (
        "plant node ended before it was ready (exit 2): plant-sim: error: no bundled "
        "scenario named nope"
    )


def test_a_rehearsal_refuses_the_in_process_virtual_bus() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "rehearse", "-i", "virtual", "-c", "x"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("hil: error: -i virtual cannot carry a rehearsal")
    assert proc.stderr.count("\n") == 1


def test_a_run_replaces_the_previous_one_only_once_it_has_finished(tmp_path: Path) -> None:
    """The run writes into OUT/incomplete; its files replace the previous run's as a set
    when it is done (publish), and until then the previous run is untouched."""
    out = tmp_path / "run"
    out.mkdir()
    for name in OUTPUT_FILES:
        (out / name).write_text("an earlier run")
    (out / "notes.txt").write_text("the user's")
    (out / "incomplete").mkdir()
    (out / "incomplete" / "ecu.log").write_text("a failed attempt")
    work = prepare_out(out)
    assert work == out / "incomplete" and list(work.iterdir()) == []  # the failed one gone
    assert all((out / name).read_text() == "an earlier run" for name in OUTPUT_FILES)
    (work / "candump.log").write_text("this run")
    (work / "metrics.json").write_text("this run")
    publish(work, out)
    assert sorted(p.name for p in out.iterdir()) == ["candump.log", "metrics.json", "notes.txt"]
    assert (out / "candump.log").read_text() == "this run"


def test_the_run_folder_must_be_writable(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("")
    with (
        pytest.raises(OutputError, match=r"--out .*afile/run: cannot create it: .*afile is not a"),
        folder_lock(tmp_path / "afile" / "run"),
    ):
        pass


def test_a_rehearsal_that_fails_at_start_up_keeps_the_previous_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("the previous run")
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "rehearse", "--scenario", "nope", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "plant node ended before it was ready (exit 2)" in proc.stderr
    assert (out / "metrics.json").read_text() == "the previous run"
    assert (out / "incomplete" / "plant.log").exists()  # the failed attempt's logs, aside


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--duration-s", "0"], "hil rehearse: error: argument --duration-s: must be a finite"),
        # the plant's own bound, checked before a broker and two nodes start
        (["--duration-s", "1e9"], "hil rehearse: error: argument --duration-s: must be <= 3600"),
        (["--seed", "-5"], "hil rehearse: error: argument --seed: must be a whole number >= 0"),
        (["--rt-priority", "500"], "hil rehearse: error: argument --rt-priority: must be a"),
        (["--compare", "--controller", "oracle"], "hil: error: --compare runs the observer"),
    ],
)
def test_rehearse_options_are_checked_before_anything_starts(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from hil.cli import main

    try:
        code = main(["rehearse", *argv])
    except SystemExit as stop:  # argparse's own usage error
        code = int(stop.code or 0)
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(message)


def test_a_second_rehearsal_into_a_held_folder_is_refused(tmp_path: Path) -> None:
    """Two runs into one --out at once used to mix their files; the second is refused."""
    from hil.rehearse import RehearsalConfig, rehearse

    out = tmp_path / "run"
    (out).mkdir()
    (out / "metrics.json").write_text("the previous run")
    with folder_lock(out), pytest.raises(RuntimeError) as err:
        rehearse(RehearsalConfig(out=out, scenario="nope", plots=False), say=lambda _s: None)
    assert str(err.value) == (
        f"--out {out}: another rehearsal is writing into it; wait for it or give another --out"
    )
    assert (out / "metrics.json").read_text() == "the previous run"
    assert not (out / "incomplete").exists()  # refused before it touched anything


def test_a_comparison_replaces_its_pair_together_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The baseline's run fails after the observer's finished: the previous pair and its
    comparison.json stay as they were (the finished observer run waits in its work
    folder)."""
    import argparse

    import hil.rehearse as rh

    out = tmp_path / "demo"
    for controller in ("observer", "baseline"):
        (out / controller).mkdir(parents=True)
        (out / controller / "metrics.json").write_text(f"previous {controller}")
    (out / "comparison.json").write_text("previous comparison")

    def fake_rehearse(cfg, *, say=print, publish_run=True):
        if cfg.controller == "baseline":
            raise RuntimeError("plant node failed (exit 2)")
        work = rh.prepare_out(cfg.out.resolve())
        (work / "metrics.json").write_text("new observer")
        metrics = {"control": dict.fromkeys(("time_to_contact_s", "t90_s")), "loop_timing": {}}
        return rh.RehearsalResult(work, "bus", metrics, None, None, 0)

    monkeypatch.setattr(rh, "rehearse", fake_rehearse)
    monkeypatch.setattr(rh, "_print_result", lambda result, pending=None: None)
    parser = argparse.ArgumentParser()
    rh.add_subparser(parser.add_subparsers())
    args = parser.parse_args(["demo", "--out", str(out), "--no-plots"])
    with pytest.raises(RuntimeError, match="plant node failed"):
        rh._compare(args)
    assert (out / "observer" / "metrics.json").read_text() == "previous observer"
    assert (out / "baseline" / "metrics.json").read_text() == "previous baseline"
    assert (out / "comparison.json").read_text() == "previous comparison"
    assert (out / "observer" / "incomplete" / "metrics.json").read_text() == "new observer"


def test_a_plant_that_hangs_mid_run_is_named_not_waited_for(tmp_path: Path) -> None:
    """A plant stopped mid-run (SIGSTOP, a stuck process) sends no more SimTicks. The ECU
    waits for them, and `hil rehearse` waited in silence for the plant to exit, an hour;
    now it names the plant once its ticks have stopped for the allowance."""
    from hil.rehearse import TickWatch, _wait_for_plant

    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    plant = Node("plant", sleeper, tmp_path / "plant.log")
    ecu = Node("ecu", sleeper)
    ticks = TickWatch()
    ticks.last_tick_s, ticks.last_tick_cycle = time.monotonic(), 1617
    started = time.monotonic()
    try:
        with pytest.raises(RuntimeError) as err:
            _wait_for_plant(
                plant, ecu, tmp_path / "ecu.log", lockstep=True, ticks=ticks, stall_s=0.5
            )
        assert time.monotonic() - started < 30.0
        assert str(err.value) == (
            "plant node still running but no SimTick on the bus for 0.5 s (since cycle 1617): "
            f"hung? see {tmp_path / 'plant.log'}"
        )
        ticks.ended = True  # after its EndOfRun a plant writes its trace: no ticks, no hang
        assert (
            _wait_for_plant(
                plant,
                ecu,
                tmp_path / "ecu.log",
                lockstep=True,
                ticks=ticks,
                stall_s=0.5,
                timeout_s=1.5,
            )
            is None
        )
    finally:
        plant.kill()
        ecu.kill()
