"""The run directory's lock (sim/loop/run_lock.py over atomic_io/dir_lock.py): one writer per run directory."""
import json
import signal
import socket
import subprocess
import sys
from dataclasses import asdict

import pytest

from atomic_io.dir_lock import DirectoryLockedError, LockHolder, acquire, read_holder, release
from sim import cli
from sim.cli.grid import CLOSED_LOOP_FIRST_SEED
from sim.loop.run_dir import EPISODES_FILE
from sim.loop.run_lock import RUN_LOCK_FILE, run_dir_lock

MAX_STEPS = 24  # takeover at 19: a handful of policy steps
#: A short grid: one idm episode on one scene, no report.
RUN_ARGS = ["--scenario", "merge", "--policy", "idm", "--episodes", "1", "--max-steps", str(MAX_STEPS),
            "--workers", "1"]
#: Seconds a test waits for a child process.
CHILD_TIMEOUT_S = 60


def _gone_pid() -> int:
    """The PID of a process that has exited (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_lock(run_dir, host: str, pid: int) -> LockHolder:
    holder = LockHolder(host=host, pid=pid, started="2030-01-01T00:00:00+00:00", command="pioformer run")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / RUN_LOCK_FILE).write_text(json.dumps(asdict(holder)))
    return holder


def _episode_keys(run_dir) -> list[str]:
    return [json.loads(line)["key"] for line in (run_dir / EPISODES_FILE).read_text().splitlines()]


@pytest.mark.parametrize("command", [
    ["run", *RUN_ARGS, "--no-report", "--out"],
    ["compare", "--scenarios", "merge", "--policies", "idm", "--episodes", "1", "--max-steps", str(MAX_STEPS),
     "--workers", "1", "--out"],
    ["report", "--no-gif"],
])
def test_a_held_run_directory_refuses_a_second_command(command, tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = acquire(run_dir, RUN_LOCK_FILE, "pioformer compare")  # as another live command would
    try:
        assert cli.main([*command, str(run_dir)]) == cli.EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith(f"pioformer {command[0]}: error: ")
        for fact in (f"PID {holder.pid}", holder.host, holder.started, "pioformer compare", "Wait for it",
                     f"remove {run_dir / RUN_LOCK_FILE}"):
            assert fact in err
        assert not (run_dir / EPISODES_FILE).exists()  # no episode ran
        assert read_holder(run_dir / RUN_LOCK_FILE) == holder  # and the holder's lock is untouched
    finally:
        release(run_dir, RUN_LOCK_FILE, holder)
    assert not (run_dir / RUN_LOCK_FILE).exists()


def test_a_stale_lock_is_taken_over_and_released_after_the_run(tmp_path, capsys):
    run_dir = tmp_path / "run"
    stale = _write_lock(run_dir, socket.gethostname(), _gone_pid())
    assert cli.main(["run", *RUN_ARGS, "--no-report", "--out", str(run_dir)]) == 0
    err = capsys.readouterr().err
    assert f"warning: taking over the stale lock {run_dir / RUN_LOCK_FILE} of pioformer run (PID {stale.pid}" in err
    assert not (run_dir / RUN_LOCK_FILE).exists()
    assert _episode_keys(run_dir) == [f"merge__idm__seed{CLOSED_LOOP_FIRST_SEED}"]
    # Resumed on the same directory: nothing run again, nothing written twice.
    assert cli.main(["run", *RUN_ARGS, "--no-report", "--out", str(run_dir)]) == 0
    assert len(_episode_keys(run_dir)) == 1 and not (run_dir / RUN_LOCK_FILE).exists()


def test_a_lock_from_another_host_is_never_taken_over(tmp_path):
    run_dir = tmp_path / "run"
    other = _write_lock(run_dir, "another-host.invalid", _gone_pid())
    with pytest.raises(DirectoryLockedError, match="another host") as info:
        with run_dir_lock(run_dir, "pioformer run"):
            pass
    assert f"remove {run_dir / RUN_LOCK_FILE}" in str(info.value)
    assert read_holder(run_dir / RUN_LOCK_FILE) == other


def test_an_unreadable_lock_counts_as_held(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / RUN_LOCK_FILE).write_text("")  # a holder between creating and filling it
    with pytest.raises(DirectoryLockedError, match="empty or unreadable"):
        acquire(run_dir, RUN_LOCK_FILE, "pioformer run")


def test_the_lock_is_released_after_an_exception(tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(RuntimeError, match="inside"):
        with run_dir_lock(run_dir, "pioformer run") as holder:
            assert read_holder(run_dir / RUN_LOCK_FILE) == holder
            raise RuntimeError("inside")
    assert not (run_dir / RUN_LOCK_FILE).exists()
    with run_dir_lock(run_dir, "pioformer run"):  # and it can be taken again
        pass


def test_the_lock_is_released_on_sigterm(tmp_path):
    run_dir = tmp_path / "run"
    code = ("import sys, time\n"
            "from sim.loop.run_lock import run_dir_lock\n"
            f"with run_dir_lock({str(run_dir)!r}, 'pioformer run'):\n"
            "    print('held', flush=True)\n"
            "    time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert (run_dir / RUN_LOCK_FILE).is_file()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=CHILD_TIMEOUT_S) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (run_dir / RUN_LOCK_FILE).exists()
