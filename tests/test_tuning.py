"""rl-zoo3's Optuna tuning shared by two workers through one PostgreSQL study (docs/tuning.md).

A throwaway PostgreSQL server runs in a temporary folder, listening on a Unix socket there
only (no TCP), as the ``postgres`` user when the tests run as root (PostgreSQL refuses to
run as root).  It is stopped and its folder removed at the end, also on failure.  The test
is skipped only where the PostgreSQL binaries or the zoo extra are missing.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3", reason="the zoo extra is not installed (pip install -e .[zoo])")
pytest.importorskip("psycopg", reason="psycopg 3 is not installed (pip install -e .[zoo])")
optuna = pytest.importorskip("optuna")

from harness.zoo import eval_env_kwargs_args  # noqa: E402
from omr_gym.hyperparams import recipe  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PORT = 5432  # only names the socket file: the server listens on no TCP port
#: One worker: rl-zoo3's SAC sampler on the shipped recipe, a budget of 1200 steps (four of the
#: recipe's 300-step training episodes; its learning_starts is 1000, so about 200 gradient
#: steps) and one evaluation episode.
WORKER_STEPS = 1200


def _binary(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _as_postgres() -> list[str]:
    """The prefix that runs a command as the ``postgres`` user when we are root."""
    if os.geteuid() != 0:
        return []
    if shutil.which("runuser") is None:
        pytest.skip("running as root without runuser: cannot start PostgreSQL as the postgres user")
    try:
        import pwd

        pwd.getpwnam("postgres")
    except KeyError:
        pytest.skip("running as root and there is no postgres user to run PostgreSQL as")
    return ["runuser", "-u", "postgres", "--"]


def _run(cmd: list[str], timeout: float = 60) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A fresh database on a throwaway PostgreSQL server; its SQLAlchemy URL (psycopg 3)."""
    binaries = {name: _binary(name) for name in ("initdb", "pg_ctl", "createdb")}
    missing = [name for name, path in binaries.items() if path is None]
    if missing:
        pytest.skip(f"PostgreSQL binaries not found: {', '.join(missing)}")
    prefix = _as_postgres()
    base = Path(tempfile.mkdtemp(prefix="omr-pg-"))
    data, sock = base / "data", base / "sock"
    started = False
    try:
        os.chmod(base, 0o755)  # the postgres user must reach data/ and sock/
        for folder in (data, sock):
            folder.mkdir()
            if prefix:
                shutil.chown(folder, "postgres", "postgres")
        _run([*prefix, binaries["initdb"], "-D", str(data), "-U", "postgres", "-A", "trust", "--no-sync", "-E", "UTF8"])
        options = f"-k {sock} -c listen_addresses='' -p {PORT} -c fsync=off"
        log = sock / "server.log"
        _run([*prefix, binaries["pg_ctl"], "-D", str(data), "-o", options, "-l", str(log), "-w", "-t", "30", "start"])
        started = True
        _run([binaries["createdb"], "-h", str(sock), "-p", str(PORT), "-U", "postgres", "omr_tuning"], timeout=30)
        yield f"postgresql+psycopg://postgres@/omr_tuning?host={sock}&port={PORT}"
    finally:
        if started:
            subprocess.run(
                [*prefix, binaries["pg_ctl"], "-D", str(data), "-m", "immediate", "-w", "-t", "30", "stop"],
                capture_output=True,
                timeout=60,
                check=False,
            )
        shutil.rmtree(base, ignore_errors=True)


def _worker(url: str, study: str, folder: Path, seed: int) -> subprocess.Popen[str]:
    """One tuning worker: the documented rl-zoo3 command, with a tiny budget."""
    cmd = [
        sys.executable, "-m", "rl_zoo3.train",
        "--algo", "sac", "--env", "OMRPathFollow-v0", "--gym-packages", "omr_gym",
        "--conf-file", str(recipe("sac")),
        "-optimize", "--storage", url, "--study-name", study, "--n-trials", "1",
        "--sampler", "random", "--pruner", "none", "--n-startup-trials", "0",
        "-n", str(WORKER_STEPS), "--n-evaluations", "1", "--eval-episodes", "1",
        "--optimization-log-path", str(folder / "trials"), "-f", str(folder / "logs"),
        "--seed", str(seed), "--num-threads", "1", "--no-optim-plots", "--verbose", "0",
        *eval_env_kwargs_args("sac"),  # rl-zoo3 evaluates on --eval-env-kwargs, not the recipe's
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
@pytest.mark.timeout(170)
def test_two_workers_share_one_postgresql_study(postgres_url, tmp_path):
    from rl_zoo3.exp_manager import ExperimentManager

    from harness.zoo import untrained_model

    study_name = "omr-sac"
    # As docs/tuning.md: create the study (and Optuna's tables) once before starting the
    # workers; two workers creating the schema of an empty database at once collide.
    optuna.create_study(storage=postgres_url, study_name=study_name, direction="maximize", load_if_exists=True)
    folders = [tmp_path / f"worker{i}" for i in range(2)]
    workers = [_worker(postgres_url, study_name, folder, seed) for seed, folder in enumerate(folders, start=1000)]
    outputs = []
    try:
        deadline = time.monotonic() + 140
        for worker in workers:
            out, _ = worker.communicate(timeout=max(1.0, deadline - time.monotonic()))
            outputs.append(out)
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.communicate()
    for worker, out in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, out[-3000:]

    study = optuna.load_study(study_name=study_name, storage=postgres_url)
    trials = study.trials
    assert len(trials) == 2
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    # Each worker process ran one of them: its --optimization-log-path holds that trial's log.
    ran = [sorted(p.name for p in (folder / "trials").iterdir()) for folder in folders]
    assert sorted(name for names in ran for name in names) == [f"trial_{t.number}" for t in trials]
    assert all(len(names) == 1 for names in ran)
    # ... concurrently: each trial started before the other finished.
    a, b = trials
    assert a.datetime_start < b.datetime_complete and b.datetime_start < a.datetime_complete
    # The objective is the mean evaluation return, minus an episode cost: finite and <= 0.
    assert all(t.value is not None and -1e3 < t.value <= 0.0 for t in trials)

    # The best trial's parameters reload into the model rl-zoo3 builds (what --trial-id does).
    manager = ExperimentManager.__new__(ExperimentManager)
    manager.algo = "sac"
    best = manager.load_trial(postgres_url, study_name)
    model = untrained_model("sac", hyperparams=best, log_folder=tmp_path / "reloaded")
    params = study.best_params
    assert model.lr_schedule(1.0) == pytest.approx(params["learning_rate"])
    assert model.batch_size == 2 ** params["batch_size_pow"]
    assert model.gamma == pytest.approx(1 - params["one_minus_gamma"])
    assert model.tau == pytest.approx(params["tau"])
    assert model.gradient_steps == params["train_freq"]
