"""Host-side tests of the SocketCAN guest harness (hil/socketcan_guest/).

Nothing here boots QEMU: run.sh is driven with a fake emulator that runs the generated
guest command on the host, which checks the plumbing (argument quoting, exit codes,
timeout, output dir) but not the guest itself. The guest is exercised by .ci/run.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
HARNESS = REPO / "hil" / "socketcan_guest"
SCRIPTS = [*sorted(HARNESS.glob("*.sh")), HARNESS / "guest-init"]

FAKE_QEMU = r"""#!/usr/bin/env bash
# Stands in for qemu-system-x86_64: runs the guest's cmd.sh on the host.
set -u
while [ $# -gt 0 ]; do
  case "$1" in -append) app=$2; shift ;; esac
  shift
done
for w in $app; do
  case "$w" in SG_WORK=*) work=${w#SG_WORK=} ;; esac
done
[ -n "${FAKE_NO_RC:-}" ] && exit 0
echo "SOCKETCAN-GUEST: vcan0 up, fake guest"
rc=0
sed "s|/tmp/home|$work/home|g" "$work/cmd.sh" | bash || rc=$?
echo "$rc" >"$work/rc"
"""


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    fake = tmp_path / "fake-qemu"
    fake.write_text(FAKE_QEMU)
    fake.chmod(0o755)
    return {
        **os.environ,
        "SOCKETCAN_GUEST_QEMU": str(fake),
        "SOCKETCAN_GUEST_SKIP_PREPARE": "1",
        "SOCKETCAN_GUEST_CACHE": str(tmp_path / "cache"),
    }


def run_sh(
    env: dict[str, str], out: Path, *args: str, extra_env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(HARNESS / "run.sh"), "-o", str(out), *args],
        env={**env, **(extra_env or {})},
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_scripts_parse(script: Path) -> None:
    shell = "sh" if script.name == "guest-init" else "bash"
    subprocess.run([shell, "-n", str(script)], check=True)


def test_exit_code_and_output_come_back(env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "out"
    cmd = 'echo "arg=[$1]"; echo file >"$SOCKETCAN_GUEST_OUT/f.txt"; exit 7'
    r = run_sh(env, out, "--", "bash", "-c", cmd, "_", "two words 'and' \"quotes\" $x")
    assert r.returncode == 7, r.stderr
    assert "arg=[two words 'and' \"quotes\" $x]" in r.stdout
    assert (out / "f.txt").read_text() == "file\n"
    assert "arg=[two words" in (out / "console.log").read_text()
    assert (out / "rc").read_text().strip() == "7"
    assert "boot_to_vcan0=" in (out / "timings").read_text()


def test_guest_runs_in_callers_cwd_with_the_repo_venv_first(
    env: dict[str, str], tmp_path: Path
) -> None:
    r = run_sh(env, tmp_path / "out", "--", "bash", "-c", 'pwd; echo "PATH=$PATH"')
    assert r.returncode == 0, r.stderr
    assert f"{REPO}\n" in r.stdout
    assert f"PATH={REPO}/.venv/bin:" in r.stdout or not (REPO / ".venv").exists()


def test_timeout_gives_124(env: dict[str, str], tmp_path: Path) -> None:
    r = run_sh(env, tmp_path / "out", "-t", "2", "--", "sleep", "30")
    assert r.returncode == 124
    assert "TIMEOUT" in r.stderr


def test_no_exit_code_from_guest_gives_125(env: dict[str, str], tmp_path: Path) -> None:
    r = run_sh(env, tmp_path / "out", "--", "true", extra_env={"FAKE_NO_RC": "1"})
    assert r.returncode == 125


def test_usage_errors(env: dict[str, str], tmp_path: Path) -> None:
    assert run_sh(env, tmp_path / "out").returncode == 2
    assert run_sh(env, tmp_path / "out", "-t", "soon", "--", "true").returncode == 2


def test_refuses_to_wipe_a_foreign_out_dir(env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "precious"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert run_sh(env, out, "--", "true").returncode == 2
    assert (out / "keep.txt").read_text() == "mine"


def test_prepare_cache_key_is_stable_and_short(tmp_path: Path) -> None:
    if shutil.which("sha256sum") is None:
        pytest.skip("no sha256sum")
    lib = HARNESS / "lib.sh"
    cmd = f". {lib}; sg_cache_dir"
    e = {**os.environ, "SOCKETCAN_GUEST_CACHE": str(tmp_path)}
    a = subprocess.run(["bash", "-c", cmd], env=e, capture_output=True, text=True, check=True)
    b = subprocess.run(["bash", "-c", cmd], env=e, capture_output=True, text=True, check=True)
    assert a.stdout == b.stdout
    assert a.stdout.startswith(f"{tmp_path}/") and len(a.stdout.strip()) == len(str(tmp_path)) + 17


def load_selftest() -> ModuleType:
    spec = importlib.util.spec_from_file_location("can_selftest", HARNESS / "can_selftest.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["can_selftest"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_selftest_reads_candump_logs_like_it_sends(tmp_path: Path) -> None:
    st = load_selftest()
    log = tmp_path / "candump.log"
    log.write_text(
        "(1.000000) vcan0 1FFFFFFE#00000000\n"  # probe: ignored
        "(1.100000) vcan0 123#DEADBEEF\n"
        "(1.200000) vcan0 1ABCDEF0#11223344\n"
        "(1.300000) vcan0 000#\n"
        "(1.400000) vcan0 456##5" + bytes(range(64)).hex().upper() + "\n"
        "(1.500000) vcan0 1FFFFFFD#454E44\n"  # END: ignored
    )
    want = [st.key(m) for m in st.frames()[:2]]
    got = st.read_log(log)
    assert got[:2] == want
    assert got[2] == (0, False, False, False, b"")
    assert got[3] == (0x456, False, True, True, bytes(range(64)))
    assert len(got) == 4
