"""Stopping when told: SIGINT and SIGTERM at every moment of evaluate.py and train.py, the
workers under the parent's SIGKILL, the MPC's compiler, a full output disk.

The command-line tests go through tests/cli_signals.py: start the script in its own
process group and TMPDIR, wait for a moment it detects (the signal handler installed, a C
compiler running, a line printed), send the signal to the process or to its group, then
check the exit status, the time to stop, the processes left (by PID, children of
children included) and the temporary files left.
"""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from cli_signals import GRID, HAS_PROC, ROOT, CliRun, check_stopped, evaluate_run, messages

from harness import files
from harness.files import KEPT_PREFIX, STAGING_PREFIX, OutputDir, PublishError

HAS_MPC = importlib.util.find_spec("casadi") is not None and shutil.which("gcc") is not None
HAS_RAY = importlib.util.find_spec("ray") is not None
HAS_ZOO = importlib.util.find_spec("rl_zoo3") is not None
#: How long the orphans of a SIGKILLed command line may take to end and remove their files.
ORPHAN_SECONDS = 30.0
needs_proc = pytest.mark.skipif(not (HAS_PROC and os.name == "posix"), reason="needs /proc and POSIX signals")
needs_mpc = pytest.mark.skipif(not HAS_MPC, reason="needs CasADi and gcc (the MPC's compiled model)")
needs_zoo = pytest.mark.skipif(not HAS_ZOO, reason="needs rl-zoo3 (the [zoo] extra)")


# --------------------------------------------------------------------------- the handling itself
def _python(script: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", script, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


@needs_proc
def test_a_stop_that_hangs_is_ended_by_the_watchdog_with_the_signal_s_status():
    script = """
import os, signal, time
from harness import signals

signals.GRACE_SECONDS = 1.0

def main():
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)
    except KeyboardInterrupt:
        time.sleep(30)  # a clean-up that never ends
    return 0

signals.run_cli("prog", main)
"""
    t0 = time.monotonic()
    done = _python(script)
    assert done.returncode == 143 and time.monotonic() - t0 < 10, done.stderr
    assert done.stderr.strip() == "still running 1 s after SIGTERM: exiting now"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_that_a_library_turned_into_its_own_error_is_still_a_stop(signum):
    """NumPy's import, interrupted in its C code, fails with an ImportError: the stop wins."""
    script = f"""
import os, signal
from harness import signals

def main():
    try:
        os.kill(os.getpid(), {int(signum)})
        signal.pause()
    except KeyboardInterrupt:
        raise ImportError('PyCapsule_Import could not import module "datetime"') from None
    return 0

signals.run_cli("prog", main)
"""
    done = _python(script)
    assert done.returncode == 128 + signum, done.stderr
    reason = "interrupted" if signum == signal.SIGINT else "terminated (SIGTERM)"
    assert done.stderr.strip() == f"prog: {reason}"


def test_an_error_without_a_stop_is_not_hidden():
    done = _python(
        "from harness import signals\ndef main():\n    raise ImportError('no module x')\nsignals.run_cli('prog', main)"
    )
    assert done.returncode == 1 and "ImportError: no module x" in done.stderr


WATCHING_WORKER = """
import sys, time
from harness import signals

signals.worker_init(int(sys.argv[1]))
print("ready", flush=True)
time.sleep(60)
"""


def watching_worker(parent: subprocess.Popen) -> subprocess.Popen:
    """A pool worker set up (``worker_init``) to watch ``parent``, which is not its own parent, once it is ready."""
    child = subprocess.Popen(
        [sys.executable, "-c", WATCHING_WORKER, str(parent.pid)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert child.stdout is not None and child.stdout.readline().strip() == "ready"
    return child


@needs_proc
def test_a_worker_whose_watched_parent_ends_is_sent_sigterm():
    """The watching thread (where the parent-death signal does not apply: here a parent that is not ours)."""
    parent = subprocess.Popen(["sleep", "60"])
    child = watching_worker(parent)
    try:
        parent.kill()
        parent.wait()
        t0 = time.monotonic()
        assert child.wait(timeout=30) == 128 + signal.SIGTERM  # WorkerExit's status
        assert time.monotonic() - t0 < 5
    finally:
        child.kill()
        parent.kill()


@needs_proc
def test_a_watched_parent_killed_and_not_yet_reaped_is_gone():
    """A zombie parent is a dead one: its reaper may wait for the worker first (pipes it reads to the end)."""
    parent = subprocess.Popen(["sleep", "60"])
    child = watching_worker(parent)
    try:
        os.kill(parent.pid, signal.SIGKILL)  # and not reaped: a zombie until parent.wait() below
        assert child.wait(timeout=30) == 128 + signal.SIGTERM
        state = (Path("/proc") / str(parent.pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
        assert state == "Z"  # the parent was still there, unreaped, when the worker ended
    finally:
        child.kill()
        parent.kill()
        parent.wait()


def await_orphans(run, leftover=frozenset(), files=True):
    """After a SIGKILL of the command line alone: wait (at most ORPHAN_SECONDS) for its orphans.

    They end and clean up on their own clock (a worker still starting up when its parent
    died, one unwinding a compiler, a Ray worker noticing its driver is gone), which a loaded
    machine stretches past any fixed sleep; the test then checks that nothing is left.  With
    ``files`` the wait is also for TMPDIR to hold nothing but ``leftover``.
    """
    deadline = time.monotonic() + ORPHAN_SECONDS
    while time.monotonic() < deadline:
        # every process it started, not only the Python ones: a Ray worker renames itself ray::IDLE
        if not run.alive() and (not files or {p.name for p in run.tmp.iterdir()} <= set(leftover)):
            return
        time.sleep(0.2)


# --------------------------------------------------------------------------- evaluate.py
@needs_proc
@needs_mpc
@pytest.mark.timeout(180)
@pytest.mark.parametrize("workers", [1, 2])
def test_nothing_outlives_a_killed_evaluate(tmp_path, workers):
    """SIGKILL of the parent alone: its workers (the parent-death signal) and compilers go within seconds."""
    run, _ = evaluate_run(tmp_path, workers, seeds=6)
    run.wait_for(lambda: len(run.workers()) >= workers - 1 and run.compiling(), "the workers compiling")
    run.signal(signal.SIGKILL, group=False)
    await_orphans(run)
    stopped = run.stopped()
    assert stopped.returncode == -signal.SIGKILL
    assert stopped.alive == [], stopped.describe()
    left = sorted(str(p.relative_to(run.tmp)) for p in run.tmp.rglob("*"))
    assert left == [], stopped.describe()  # omr-eval-workers-*, omr_mpc_jit_*: removed


@needs_mpc
@pytest.mark.timeout(300)
def test_a_missing_compiler_falls_back_to_the_virtual_machine(tmp_path):
    """The one genuine fallback: no compiler at all (here: $CC names one that does not exist)."""
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), "--agents", "MPC15", "--episode-seconds", "2", "--out", str(out)],
        cwd=ROOT,
        env={**os.environ, "CC": str(tmp_path / "no-such-cc")},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "MPC model compilation failed, using CasADi's virtual machine: cannot run the C compiler" in done.stderr
    assert json.loads((out / "results.json").read_text())["agents"]["MPC15"]["steps"] == 40


@needs_mpc
def test_a_compiler_killed_by_a_stop_signal_is_an_interrupt_not_a_fallback(monkeypatch):
    import casadi as ca

    from agents.jit import compile_function

    x = ca.SX.sym("x")
    # A "compiler" that a stop signal ends (SIGTERM: a background job of the shell ignores SIGINT).
    monkeypatch.setenv("CC", "sh -c 'kill -TERM $$'")
    with pytest.raises(KeyboardInterrupt, match="stopped by SIGTERM"):
        compile_function(ca.Function("f", [x], [2 * x]))
    monkeypatch.setenv("CC", "sh -c 'exit 1'")  # one that fails: the fallback's case
    from agents.jit import NoCompiler

    with pytest.raises(NoCompiler, match="exited with status 1"):
        compile_function(ca.Function("f", [x], [2 * x]))


# --------------------------------------------------------------------------- writing the files
@needs_proc
def test_a_stop_during_the_swap_of_the_files_waits_for_the_swap(tmp_path):
    """SIGINT between two files of the swap: every file is in place, then the interrupt, which says so."""
    script = """
import os, signal, sys
from harness import signals
from harness.files import OutputDir

signals.install()
replace = os.replace

def replace_then_interrupt(src, dst):
    replace(src, dst)
    if ".evaluate-run-" not in str(dst):  # a file of the swap, not of the staging
        os.kill(os.getpid(), signal.SIGINT)

os.replace = replace_then_interrupt
try:
    OutputDir.check(sys.argv[1]).publish({"a.txt": b"1", "b.txt": b"2", "c/d.txt": b"3"})
except signals.Interrupted as stop:
    print(stop.exit_status, stop.note)
"""
    out = tmp_path / "out"
    done = _python(script, str(out))
    assert done.stdout.strip() == f"130 the run's 3 files were written to {out} first", done.stderr
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == ["a.txt", "b.txt", "c/d.txt"]
    assert not list(out.glob(f"{STAGING_PREFIX}*"))


def test_a_full_disk_keeps_the_run_s_files_under_tmpdir(tmp_path, monkeypatch):
    """The writer raising ENOSPC (a full disk without a mount): one line, and the files are kept."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))

    def full(filename, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(filename))

    monkeypatch.setattr(files, "write_text_atomic", full)
    out = OutputDir.check(tmp_path / "out")
    content = {"results.json": b"{}\n", "figures/a.png": b"png"}
    with pytest.raises(PublishError) as error:
        out.publish(content)
    (kept,) = tmp.glob(f"{KEPT_PREFIX}*")
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"cannot write the run's files to {str(out.path)!r} (")
    assert message.endswith(f"results.json: No space left on device); the 2 files are kept in {kept}")
    assert error.value.kept == kept
    assert {n: (kept / n).read_bytes() for n in content} == content
    assert list(out.path.iterdir()) == []  # no staging folder left


def _tmpfs(path: Path, size: str):
    """Mount a tmpfs of ``size`` at ``path`` (root only), or skip."""
    if os.name != "posix" or os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


@pytest.mark.timeout(300)
def test_a_full_output_disk_exits_1_with_one_line_and_keeps_the_results(tmp_path):
    out = tmp_path / "small"
    _tmpfs(out, "24k")  # the probe passes; the figures do not fit
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    try:
        command = [sys.executable, str(ROOT / "evaluate.py"), "--agents", "NC,VC", "--episode-seconds", "5"]
        done = subprocess.run(
            [*command, "--out", str(out)],
            cwd=ROOT,
            env={**os.environ, "TMPDIR": str(tmp)},
            capture_output=True,
            text=True,
            timeout=300,
        )
        left = sorted(p.name for p in out.iterdir())
    finally:
        _umount(out)
    assert done.returncode == 1, done.stderr
    (kept,) = tmp.glob(f"{KEPT_PREFIX}*")
    (line,) = messages(done.stderr)
    assert line.startswith(f"evaluate.py: error: cannot write the run's files to {str(out)!r} (")
    assert line.endswith(f"No space left on device); the 5 files are kept in {kept}")
    assert json.loads((kept / "results.json").read_text())["agents"].keys() == {"NC", "VC"}
    assert sorted(p.name for p in (kept / "figures").iterdir()) == ["NC.png", "VC.png", "comparison.png"]
    assert left == []  # nothing half-written: no staging folder, no partial file


# --------------------------------------------------------------------------- train.py
def test_a_model_the_run_directory_refuses_is_kept_resumable(tmp_path, monkeypatch):
    from harness.pipeline import keep_model, make_ppo, make_vec_env, prepare_resume
    from harness.train_options import TrainOptions

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    options = TrainOptions(num_envs=2, n_steps=64, batch_size=64, total_timesteps=256, output_dir=str(tmp_path))
    model = make_ppo(options, make_vec_env(options), tmp_path)
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "run" / "checkpoints" / "ppo_64_steps.zip"))
    error = keep_model(model, options, tmp_path / "run", full)
    (kept,) = tmp.glob("omr-train-kept-*/checkpoints/ppo_kept_0_steps.zip")
    assert str(error) == (
        f"cannot write into {tmp_path / 'run'} ({full.filename}: No space left on device); the model at step 0 "
        f"is kept in {kept} (--resume {kept} continues it)"
    )
    plan = prepare_resume(kept)
    assert plan.timesteps == 0 and plan.options.total_timesteps == 256 and plan.run_dir == kept.parent.parent


def test_a_run_directory_the_disk_refuses_is_one_line_and_trains_nothing(tmp_path, monkeypatch):
    import harness.pipeline as pipeline
    from harness.train_options import TrainOptions

    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "runs"))
    trained = []
    monkeypatch.setattr(pipeline, "create_run_dir", lambda options: (_ for _ in ()).throw(full))
    monkeypatch.setattr(pipeline, "_start", lambda *args: trained.append(args))
    with pytest.raises(pipeline.RunDirError) as error:
        pipeline.train(TrainOptions(output_dir=str(tmp_path / "runs")))
    assert (
        str(error.value)
        == f"cannot create a run directory in {tmp_path / 'runs'}: {tmp_path / 'runs'}: No space left on device"
    )
    assert trained == [] and error.value.kept is None
    other = PermissionError(errno.EACCES, os.strerror(errno.EACCES))  # not a disk's failure: raised as it is
    monkeypatch.setattr(pipeline, "create_run_dir", lambda options: (_ for _ in ()).throw(other))
    with pytest.raises(PermissionError):
        pipeline.train(TrainOptions(output_dir=str(tmp_path / "runs")))


@needs_proc
def test_a_checkpoint_killed_mid_write_leaves_the_previous_one_loadable_and_resumable(tmp_path):
    """SIGKILL while a checkpoint is being written: the earlier checkpoints are whole, the new one absent."""
    script = """
import sys
from pathlib import Path
from harness.pipeline import create_run_dir, make_ppo, make_vec_env, save_stage
from harness.train_options import TrainOptions

options = TrainOptions(num_envs=2, n_steps=64, batch_size=64, total_timesteps=4096, output_dir=sys.argv[1])
run_dir = create_run_dir(options)
model = make_ppo(options, make_vec_env(options), run_dir)
model.num_timesteps = 1024
save_stage(model, run_dir / "checkpoints" / "ppo_1024_steps.zip", options, "checkpoint")
save_stage(model, run_dir / "ppo_omr.zip", options, "ppo")

def half_then_hang(path, *args, **kwargs):
    Path(path).write_bytes(b"PK half a zip")
    print("writing", flush=True)
    import time
    time.sleep(600)

model.save = half_then_hang
model.num_timesteps = 2048
save_stage(model, run_dir / "ppo_omr.zip", options, "ppo")  # the same name: replaced atomically or not at all
"""
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path / "runs")], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "writing"
        proc.kill()
        proc.wait(timeout=30)
    finally:
        proc.kill()
    from agents.model_files import read_metadata
    from agents.policy import PolicyAgent
    from harness.pipeline import prepare_resume

    (run_dir,) = (tmp_path / "runs").iterdir()
    for name, steps in (("checkpoints/ppo_1024_steps.zip", 1024), ("ppo_omr.zip", 1024)):
        assert read_metadata(run_dir / name)["timesteps"] == steps  # the earlier file, whole
        PolicyAgent.load(run_dir / name)
    assert prepare_resume(run_dir / "checkpoints" / "ppo_1024_steps.zip").timesteps == 1024


@pytest.mark.slow  # a PPO run on a disk that fills up
@pytest.mark.timeout(300)
def test_train_on_a_full_disk_exits_1_and_keeps_the_model_resumable(tmp_path):
    runs = tmp_path / "small"
    _tmpfs(runs, "96k")  # args.json and the logs fit; a checkpoint does not
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    args = ["--total-timesteps", "1024", "--num-envs", "4", "--n-steps", "64", "--batch-size", "64"]
    args += ["--eval-freq", "100000", "--checkpoint-freq", "256", "--bc-episodes", "0", "--expert", "feasible"]
    args += ["--no-progress", "--output-dir", str(runs)]
    try:
        command = [sys.executable, str(ROOT / "train.py"), *args]
        done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    finally:
        _umount(runs)
    assert done.returncode == 1, done.stdout + done.stderr
    (kept,) = tmp.glob("omr-train-kept-*/checkpoints/ppo_kept_*_steps.zip")
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"train.py: error: cannot write into {runs}/"), done.stderr
    assert "No space left on device" in last
    assert last.endswith(f"is kept in {kept} (--resume {kept} continues it)")
    assert "Traceback" not in done.stderr
    from agents.policy import PolicyAgent
    from harness.pipeline import prepare_resume

    PolicyAgent.load(kept)
    plan = prepare_resume(kept)  # what --resume checks before continuing
    assert plan.run_dir == kept.parent.parent and plan.options.total_timesteps == 1024


# --------------------------------------------------------------------------- Ray
@needs_proc
@needs_mpc
@pytest.mark.slow  # a local Ray instance
@pytest.mark.timeout(300)
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (the [cluster] extra)")
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_local_ray_instance_ends_with_evaluate(tmp_path, signum):
    """SIGTERM (which ray.init takes over) exits 143; after SIGKILL nothing of the instance is left running."""
    out = tmp_path / "out"
    args = [*GRID, "--seeds", "6", "--workers", "2", "--ray-address", "local", "--out", str(out)]
    # A short TMPDIR: Ray's sockets live below it, and a socket's path has at most 107 bytes.
    tmp = Path(tempfile.mkdtemp(prefix="omr-ray-test-"))
    try:
        run = CliRun("evaluate.py", args, tmp / "tmp", {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"})
        run.wait_for(run.compiling, "a C compiler in a Ray task", timeout=240)
        run.signal(signum, group=False)
        if signum == signal.SIGKILL:
            await_orphans(run, leftover={"ray"})
        stopped = run.stopped()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if signum == signal.SIGTERM:
        check_stopped(stopped, signum, "evaluate.py: terminated (SIGTERM); nothing written")
    else:
        assert stopped.alive == [], stopped.describe()
        assert stopped.tmp_left == ["ray"], stopped.describe()  # Ray's session logs only
    assert not out.exists()


# --------------------------------------------------------------------------- benchmarks/baselines.py
def _baselines_run(tmp_path: Path) -> CliRun:
    """benchmarks/baselines.py training PPO, up to the rl-zoo3 child running (MPC15's cache given)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "mpc15.json").write_text('{"constant_guarded": {}}\n')  # the cache: no MPC episodes to run first
    args = ["--algos", "ppo", "--seeds", "1", "--steps", "ppo=1000000", "--out", str(out)]
    run = CliRun("benchmarks/baselines.py", args, tmp_path / "tmp")
    run.wait_for(lambda: run.printed("training ppo") and bool(run.workers()), "the rl-zoo3 training running")
    return run


@needs_proc
@needs_zoo
@pytest.mark.timeout(180)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_ends_the_baselines_training_with_its_command_line(tmp_path, signum):
    run = _baselines_run(tmp_path)
    run.signal(signum, group=False)  # the parent only: the training runs in a process group of its own
    stopped = run.stopped()
    check_stopped(
        stopped, signum, "baselines.py: " + ("interrupted" if signum == signal.SIGINT else "terminated (SIGTERM)")
    )


@needs_proc
@needs_zoo
@pytest.mark.timeout(180)
def test_the_baselines_training_dies_with_a_killed_command_line(tmp_path):
    run = _baselines_run(tmp_path)
    run.signal(signal.SIGKILL, group=False)
    await_orphans(run, files=False)
    stopped = run.stopped()
    assert stopped.returncode == -signal.SIGKILL
    assert stopped.alive == [], stopped.describe()


def test_an_orphaned_worker_removes_the_pool_folder_while_another_still_writes_in_it(tmp_path, monkeypatch):
    """The pool's workers end together: one pass of rmtree can meet another worker's late files."""
    import threading

    from harness import signals

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a parent that is gone
    folder = tmp_path / "omr-eval-workers-x"
    folder.mkdir()
    monkeypatch.setattr(signals._Worker, "parent", dead.pid)
    monkeypatch.setattr(signals._Worker, "direct", False)
    monkeypatch.setattr(signals._Worker, "tmpdir", str(folder))
    stop = time.monotonic() + 0.3

    def other_worker() -> None:  # keeps writing build files for a moment, as a dying compiler does
        k = 0
        while time.monotonic() < stop:
            build = folder / f"omr_mpc_jit_{k}"
            try:
                build.mkdir(parents=False)
                (build / "omr_mpc.c").write_text("int f;\n")
            except OSError:
                pass
            k += 1

    writer = threading.Thread(target=other_worker)
    writer.start()
    time.sleep(0.02)
    signals._remove_orphaned_tmpdir()
    writer.join()
    assert not folder.exists()  # a later pass removed what the first one found not yet empty
    monkeypatch.setattr(signals._Worker, "parent", os.getpid())  # a live parent: the folder is its own
    folder.mkdir()
    signals._remove_orphaned_tmpdir()
    assert folder.exists()
