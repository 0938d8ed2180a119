"""Sweeps on Dask, and long sweeps that lose nothing: kills, retries, resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from ccdt_jax import SweepSpec, run_sweep
from ccdt_jax._batch._distributed import chunk_task, run_sweep_dask
from ccdt_jax._batch._zarr_store import done_chunks

distributed = pytest.importorskip("distributed")

KEYS = ("measured_ultimate_bound", "epsilon_measured_bound", "max_containment_error",
        "final_containment_error", "control_effort", "leader_model_settling_time", "num_steps")


def _spec(runs=24, t_final=2.0, **kwargs):
    base = dict(scenario="example1", overrides=(f"t_final={t_final}", "dt_output=0.02"),
                grid={"mu1": (1.5, 3.0), "seed": tuple(range(runs // 2))}, block_size=4,
                chunk_size=8, name="dist")
    base.update(kwargs)
    return SweepSpec(**base)


def _assert_same_numbers(a, b):
    for key in KEYS:
        np.testing.assert_array_equal(a[key].values, b[key].values, err_msg=key)
    assert list(a["status"].values.astype(str)) == list(b["status"].values.astype(str))
    np.testing.assert_array_equal(a["mu1"].values, b["mu1"].values)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster:
        with distributed.Client(cluster) as c:
            yield c


def test_dask_sweep_equals_the_in_process_sweep(tmp_path, client):
    spec = _spec()
    local = run_sweep(spec, tmp_path / "local", progress=False)
    remote = run_sweep_dask(spec, tmp_path / "dask", client=client, progress=False)
    _assert_same_numbers(local.dataset, remote.dataset)
    assert remote.stats["status_counts"] == {"ok": 24}
    assert remote.stats["dask"]["workers"] == 2
    assert (tmp_path / "dask" / "results.zarr").is_dir()
    assert done_chunks(tmp_path / "dask") == [0, 1, 2]
    import warnings

    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "falling back to non-consolidated" warning
        store = xr.open_zarr(tmp_path / "dask" / "results.zarr", consolidated=True)
    assert store.sizes["run"] == 24


def test_the_workers_use_the_drivers_compiled_program_caches(tmp_path, client):
    """A spawned worker holds none of the driver's JAX settings: the sweep hands it the
    driver's cache directory (the session's, tests/conftest.py), so that a worker loads
    what the driver, another worker or an earlier sweep compiled instead of compiling it
    again (before, every new cluster traced and compiled every program anew)."""
    from ccdt_jax._program_cache import caches_directory

    directory = caches_directory()
    assert directory is not None
    run_sweep_dask(_spec(runs=8), tmp_path / "d", client=client, progress=False)

    def worker_caches():
        import jax

        from ccdt_jax._program_cache import caches_directory

        return (str(jax.config.jax_compilation_cache_dir), str(caches_directory()))

    seen = client.run(worker_caches)
    assert len(seen) == 2 and set(seen.values()) == {(str(directory), str(directory))}


def flaky_task(spec, index, out):
    """Chunk 1 always raises; chunk 2 kills its worker on its first try."""
    attempts = Path(out) / f"attempts_{index}"
    tries = len(attempts.read_text()) if attempts.exists() else 0
    attempts.write_text("x" * (tries + 1))
    if index == 1:
        raise RuntimeError("injected failure")
    if index == 2 and tries == 0:
        os._exit(1)
    return chunk_task(spec, index, out)


@pytest.mark.slow
def test_a_two_layer_cpl_sweep_on_dask_equals_the_in_process_one(tmp_path, client):
    spec = _spec(grid={"fdi.*.slope": (0.02, 0.5), "seed": (0, 1)}, layers=("twin", "single"),
                 attack="fdi")
    local = run_sweep(spec, tmp_path / "local", progress=False)
    remote = run_sweep_dask(spec, tmp_path / "dask", client=client, progress=False)
    for key in KEYS:
        np.testing.assert_array_equal(local.dataset[key].values, remote.dataset[key].values)
    assert list(remote.dataset["layer"].values.astype(str)) == ["twin"] * 4 + ["single"] * 4
    np.testing.assert_array_equal(remote.dataset["fdi.*.slope"].values,
                                  local.dataset["fdi.*.slope"].values)


def test_a_failing_chunk_is_retried_then_flagged_and_resume_completes_it(tmp_path, client):
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    spec = _spec()
    out = tmp_path / "flaky"
    result = run_sweep_dask(spec, out, client=client, progress=False, retries=2,
                            task=flaky_task)
    status = result.dataset["status"].values.astype(str)
    assert all(s.startswith("chunk_failed") for s in status[8:16])
    assert set(status[:8]) == {"ok"} and set(status[16:]) == {"ok"}  # the sweep went on
    assert np.all(np.isnan(result.dataset["measured_ultimate_bound"].values[8:16]))
    assert list(result.stats["failed_chunks"]) == ["1"]
    # One try and two retries at least. Dask runs a task at least once per scheduling:
    # when chunk 2's worker dies just after chunk 1 failed there, that failure report can
    # be lost and chunk 1 rescheduled, so a fourth try is legitimate.
    assert len((out / "attempts_1").read_text()) >= 3
    assert len((out / "attempts_2").read_text()) >= 2  # its worker died, it ran again
    resumed = run_sweep_dask(spec, out, client=client, progress=False, resume=True)
    assert resumed.stats["resumed_chunks"] == 2 and resumed.stats["computed_runs"] == 8
    _assert_same_numbers(resumed.dataset, run_sweep(spec, tmp_path / "ref",
                                                    progress=False).dataset)


def _spec_file(tmp_path, runs, t_final):
    path = tmp_path / "spec.toml"
    path.write_text(
        f'name = "kill"\nscenario = "example1"\nset = ["t_final={t_final}", "dt_output=0.02"]\n'
        f"[axes]\nmu1 = [1.5, 3.0]\nseed = {{ count = {runs // 2} }}\n"
        "[engine]\nblock_size = 4\nchunk_size = 8\n")
    return path


def _kill_midway(command, ready, timeout=240):
    """Start `command` in its own process group; SIGKILL the group once `ready()`."""
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + timeout
    while not ready():
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended (code {proc.returncode}) before the kill")
        if time.time() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError("the sweep made no progress")
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["in-process", "dask"])
def test_a_sweep_killed_with_sigkill_resumes_to_the_uninterrupted_result(tmp_path, capsys,
                                                                         mode):
    from ccdt_jax._cli import main

    spec_path = _spec_file(tmp_path, runs=96, t_final=6.0)
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "ccdt_jax._cli", "sweep", str(spec_path), "--out",
               str(out), "--json", "--no-figures"]
    extra = ["--dask-local", "2"] if mode == "dask" else []
    if mode == "dask":
        def ready():
            return (out / "done").is_dir() and len(done_chunks(out)) >= 2
    else:
        def ready():
            return len(list((out / "chunks").glob("chunk_*.nc"))) >= 2 if out.exists() else False
    _kill_midway(command + extra, ready)
    finished = (len(done_chunks(out)) if mode == "dask"
                else len(list((out / "chunks").glob("chunk_*.nc"))))
    assert 2 <= finished < 12, "the kill should land midway"
    code = main(["sweep", str(spec_path), "--out", str(out), "--resume", "--json",
                 "--no-figures"] + extra)
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and report["resumed_chunks"] == finished
    assert report["status_counts"] == {"ok": 96}
    import xarray as xr

    resumed = (xr.open_zarr(out / "results.zarr", consolidated=False).load() if mode == "dask"
               else xr.load_dataset(out / "results.nc"))
    reference = run_sweep(_spec(runs=96, t_final=6.0, name="kill"), tmp_path / "ref",
                          progress=False).dataset
    _assert_same_numbers(resumed, reference)


def test_the_slurm_recipe_builds_a_valid_job_script():
    # SLURM itself is not on this machine: build the README's cluster with no jobs (nothing
    # is submitted) and check the job script that dask-jobqueue would submit.
    pytest.importorskip("dask_jobqueue")
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "sweeps" / "slurm_cluster.py"
    spec = importlib.util.spec_from_file_location("slurm_cluster", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cluster = module.make_cluster(jobs=0, queue="compute", account="acct")
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -p compute" in script and "#SBATCH -A acct" in script
    assert "#SBATCH --cpus-per-task=1" in script and "--nthreads 1" in script
    assert "distributed.cli.dask_worker" in script and "JAX_PLATFORMS=cpu" in script


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_of_a_dask_sweep_is_one_line_and_counts_right(tmp_path):
    """A terminal's Ctrl-C reaches every process of the group: the workers ignore it (no
    worker tracebacks), and the count of safe chunks is taken once they are gone, so it
    equals the done markers on disk."""
    spec_path = _spec_file(tmp_path, runs=96, t_final=6.0)
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ccdt_jax._cli", "sweep", str(spec_path), "--out", str(out),
         "--json", "--no-figures", "--dask-local", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 240
    while not ((out / "done").is_dir() and len(done_chunks(out)) >= 2):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "the sweep made no progress"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    error = json.loads(stdout.strip().splitlines()[-1])["error"]
    assert error.startswith(f"interrupted: {len(done_chunks(out))} of 12 chunks are safe")


@pytest.mark.slow
def test_scenario_field_sweeps_run_on_dask_as_in_process(tmp_path, client):
    """An attack field and an initial-state field vary per run (one run table); a design
    field makes one variant per value, each a Dask sweep of its own, then combined."""
    spec = _spec(grid={"followers.*.attack.offset": (0.0, 0.3), "initial.high": (0.5, 1.0),
                       "seed": (0, 1)})
    local = run_sweep(spec, tmp_path / "local", progress=False)
    remote = run_sweep_dask(spec, tmp_path / "dask", client=client, progress=False)
    for key in KEYS:
        np.testing.assert_array_equal(local.dataset[key].values, remote.dataset[key].values)
    np.testing.assert_array_equal(remote.dataset["initial.high"].values,
                                  local.dataset["initial.high"].values)
    spec = _spec(grid={"gains.alpha1_tilde": (1.0, 2.0), "seed": (0, 1)})
    local = run_sweep(spec, tmp_path / "local-variants", progress=False)
    remote = run_sweep_dask(spec, tmp_path / "dask-variants", client=client, progress=False)
    assert remote.stats["variants"] == 2
    assert (tmp_path / "dask-variants" / "variants" / "001" / "results.zarr").is_dir()
    for key in KEYS:
        np.testing.assert_array_equal(local.dataset[key].values, remote.dataset[key].values)
    np.testing.assert_array_equal(remote.dataset["gains.alpha1_tilde"].values,
                                  [1.0, 1.0, 2.0, 2.0])
