"""Sweeps that lose nothing and never count a run twice: kills at random points, corrupt
chunks, a changed layout on resume and a second writer, in-process and on Dask."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import ccdt_jax as cj
from ccdt_jax import SweepSpec, run_sweep
from ccdt_jax._batch._zarr_store import done_chunks
from ccdt_jax._cli import main
from ccdt_jax._output_lock import output_lock

KEYS = ("measured_ultimate_bound", "epsilon_measured_bound", "max_containment_error",
        "final_containment_error", "control_effort", "leader_model_settling_time", "num_steps")


def _spec(runs=48, t_final=2.0, chunk=8, **kwargs):
    base = dict(scenario="example1", overrides=(f"t_final={t_final}", "dt_output=0.02"),
                grid={"mu1": (1.5, 3.0), "seed": tuple(range(runs // 2))}, block_size=4,
                chunk_size=chunk, name="faults")
    base.update(kwargs)
    return SweepSpec(**base)


def _assert_every_run_once_and_equal(got, want):
    runs = got["run"].values
    np.testing.assert_array_equal(np.sort(runs), np.arange(want.sizes["run"]))
    assert np.unique(runs).size == runs.size, "a run is stored twice"
    got = got.sortby("run")
    for key in KEYS:
        np.testing.assert_array_equal(got[key].values, want[key].values, err_msg=key)
    assert list(got["status"].values.astype(str)) == list(want["status"].values.astype(str))


def test_resume_with_another_chunk_size_is_refused_and_never_doubles_a_run(tmp_path):
    # The case: a finished sweep in chunks of 8, three chunks lost, then a resume
    # with chunks of 4 wrote 240 rows for 192 runs.
    out = tmp_path / "s"
    full = run_sweep(_spec(), out, progress=False)
    for c in (3, 4, 5):
        (out / "chunks" / f"chunk_{c:06d}.nc").unlink()
    manifest = (out / "manifest.json").read_text()
    with pytest.raises(cj.ScenarioError, match="started with chunk size 8"):
        run_sweep(_spec(chunk=4), out, progress=False, resume=True)
    assert (out / "manifest.json").read_text() == manifest  # untouched
    assert len(list((out / "chunks").glob("chunk_*.nc"))) == 3
    resumed = run_sweep(_spec(), out, progress=False, resume=True)
    assert resumed.stats["computed_runs"] == 24
    _assert_every_run_once_and_equal(resumed.dataset, full.dataset)


def test_the_cli_refuses_a_resume_with_another_chunk_size(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["sweep", "example1", "--runs", "8", "--block-size", "4", "--chunk-size", "4",
                 "--out", str(out), "--json", "--no-figures"]) == 0
    capsys.readouterr()
    code = main(["sweep", "example1", "--runs", "8", "--block-size", "4", "--chunk-size", "8",
                 "--out", str(out), "--json", "--no-figures", "--resume"])
    assert code == 2
    assert "started with chunk size 4" in json.loads(capsys.readouterr().out)["error"]


def test_a_corrupt_chunk_is_recomputed_on_resume_and_says_so(tmp_path, capsys):
    out = tmp_path / "s"
    full = run_sweep(_spec(), out, progress=False)
    path = out / "chunks" / "chunk_000002.nc"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # truncated to half
    resumed = run_sweep(_spec(), out, progress=False, resume=True)
    assert resumed.stats["recomputed_chunks"] == [2] and resumed.stats["computed_runs"] == 8
    assert "chunk 2 is unusable" in capsys.readouterr().err
    assert list((out / "chunks" / "corrupt").glob("chunk_000002.nc.*"))  # kept, set aside
    _assert_every_run_once_and_equal(resumed.dataset, full.dataset)


def test_a_chunk_holding_other_runs_is_recomputed(tmp_path):
    out = tmp_path / "s"
    full = run_sweep(_spec(), out, progress=False)
    # Chunk 1's file replaced by chunk 0's: it opens, but holds the wrong runs.
    (out / "chunks" / "chunk_000001.nc").write_bytes(
        (out / "chunks" / "chunk_000000.nc").read_bytes())
    resumed = run_sweep(_spec(), out, progress=False, resume=True)
    assert resumed.stats["recomputed_chunks"] == [1]
    _assert_every_run_once_and_equal(resumed.dataset, full.dataset)


def test_a_second_writer_of_one_directory_is_refused(tmp_path):
    out = tmp_path / "s"
    with output_lock(out, "sweep"):  # as if another ccdt sweep were writing it
        with pytest.raises(cj.ScenarioError, match="being written by another ccdt sweep"):
            run_sweep(_spec(), out, progress=False)
        assert not (out / "manifest.json").exists()
    run_sweep(_spec(runs=8), out, progress=False)  # the lock is free again


# -- fault injection: SIGKILL at random points, then --resume --------------------------------

RUNS, BLOCK, CHUNK = 768, 16, 64  # 12 chunks of a few tenths of a second each


def _spec_file(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(
        'name = "faults"\nscenario = "example1"\nset = ["t_final=6.0", "dt_output=0.02"]\n'
        f"[axes]\nmu1 = [1.5, 3.0]\nseed = {{ count = {RUNS // 2} }}\n"
        f"[engine]\nblock_size = {BLOCK}\nchunk_size = {CHUNK}\n")
    return path


def _environment():
    """The kills' processes share the session's caches (tests/conftest.py), Dask workers
    included: each restart loads the programs the first process compiled, as do the
    in-process reference sweep and the other mode's loop (the same spec)."""
    return dict(os.environ)


def _finished(out: Path, mode: str) -> int:
    if mode == "dask":
        return len(done_chunks(out)) if (out / "done").is_dir() else 0
    return len(list((out / "chunks").glob("chunk_*.nc"))) if (out / "chunks").is_dir() else 0


def _start(command, env):
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=env, text=True)


def _kill_at_a_random_point(proc, out, mode, rng, timeout=300):
    """SIGKILL the sweep's process group once it has written 0-2 more chunks, at a random
    moment after that; True if it was killed, False if it finished first."""
    target = _finished(out, mode) + int(rng.integers(0, 3))
    deadline = time.time() + timeout
    while _finished(out, mode) < target:
        if proc.poll() is not None:
            return False
        assert time.time() < deadline, "the sweep made no progress"
        time.sleep(0.02)
    time.sleep(float(rng.uniform(0.0, 0.4)))
    if proc.poll() is not None:
        return False
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return True


def test_one_sigkill_midway_then_resume_gives_every_run_once(tmp_path, capsys):
    """The fast tier's kill: a ccdt sweep process killed (SIGKILL, its whole group) once
    its first chunk is on disk, then resumed: every run once, each number equal to an
    uninterrupted sweep's. The random-point loops below repeat this many times."""
    runs, block, chunk = 32, 4, 8
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(
        'name = "faults"\nscenario = "example1"\nset = ["t_final=2.0", "dt_output=0.02"]\n'
        f"[axes]\nmu1 = [1.5, 3.0]\nseed = {{ count = {runs // 2} }}\n"
        f"[engine]\nblock_size = {block}\nchunk_size = {chunk}\n")
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "ccdt_jax._cli", "sweep", str(spec_path), "--out",
               str(out), "--json", "--no-figures", "--devices", "1"]
    proc = _start(command, dict(os.environ))
    deadline = time.time() + 300
    while _finished(out, "in-process") < 1 and proc.poll() is None:
        assert time.time() < deadline, "the sweep made no progress"
        time.sleep(0.01)
    killed = proc.poll() is None
    if killed:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done_before = _finished(out, "in-process")
    code = main(["sweep", str(spec_path), "--out", str(out), "--resume", "--json",
                 "--no-figures", "--devices", "1"])
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and report["status_counts"] == {"ok": runs}
    if killed and done_before < runs // chunk:
        assert report["computed_runs"] == runs - done_before * chunk, report
    want = run_sweep(_spec(runs=runs, block_size=block, chunk=chunk), tmp_path / "reference",
                     progress=False, devices=1).dataset
    _assert_every_run_once_and_equal(xr.load_dataset(out / "results.nc"), want)


@pytest.mark.slow
@pytest.mark.parametrize("mode, kills", [("in-process", 6), ("dask", 4)])
def test_sigkill_at_random_points_then_resume_gives_every_run_once(tmp_path, capsys, mode,
                                                                  kills):
    rng = np.random.default_rng({"in-process": 1, "dask": 2}[mode])
    spec_path = _spec_file(tmp_path)
    out = tmp_path / "killed"
    env = _environment()
    command = [sys.executable, "-m", "ccdt_jax._cli", "sweep", str(spec_path), "--out",
               str(out), "--json", "--no-figures"]
    if mode == "dask":
        command += ["--dask-local", "2"]
    landed = 0
    for k in range(kills):
        proc = _start(command + (["--resume"] if k else []), env)
        if k == 1:
            # A second resume while this one runs is refused, and changes nothing.
            lock, deadline = out / ".lock", time.time() + 120
            # The lock holds "PID COMMAND".
            while not (lock.exists() and lock.read_text().split()[:1] == [str(proc.pid)]):
                assert proc.poll() is None and time.time() < deadline, "no lock taken"
                time.sleep(0.05)
            rival = subprocess.run(command + ["--resume"], env=env, capture_output=True,
                                   text=True, timeout=120)
            assert rival.returncode == 2, rival.stdout
            assert "being written by another ccdt sweep" in json.loads(rival.stdout)["error"]
        landed += _kill_at_a_random_point(proc, out, mode, rng)
        if k == 2 and mode == "in-process" and _finished(out, mode):
            # A chunk half-written to disk by a failing drive: the resume recomputes it.
            victim = sorted((out / "chunks").glob("chunk_*.nc"))[0]
            victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
        if k == 3:
            # A resume with another layout is refused before it writes anything.
            refused = subprocess.run(command + ["--resume", "--chunk-size", str(2 * CHUNK)],
                                     env=env, capture_output=True, text=True, timeout=120)
            assert refused.returncode == 2
            assert f"started with chunk size {CHUNK}" in json.loads(refused.stdout)["error"]
    assert landed >= kills - 1, "most kills should land midway"
    code = main(["sweep", str(spec_path), "--out", str(out), "--resume", "--json",
                 "--no-figures"] + (["--dask-local", "2"] if mode == "dask" else []))
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and report["status_counts"] == {"ok": RUNS}
    got = (xr.open_zarr(out / "results.zarr").load() if mode == "dask"
           else xr.load_dataset(out / "results.nc"))
    want = run_sweep(_spec(runs=RUNS, t_final=6.0, block_size=BLOCK, chunk=CHUNK),
                     tmp_path / "reference", progress=False).dataset
    _assert_every_run_once_and_equal(got, want)
