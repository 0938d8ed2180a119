"""The two tiers of tests/conftest.py: ``--full`` collects every test, the fast tier all
but the slow ones, and the fast tier keeps a test of every test file, of every ``ccdt``
command and of each independent check."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: A pytest plugin that writes each collected test with its tier, one a line.
LISTER = '''
import os

def pytest_collection_finish(session):
    with open(os.environ["CCDT_TIER_LIST"], "w") as out:
        for item in session.items:
            tier = "slow" if item.get_closest_marker("slow") else "fast"
            out.write(f"{tier} {item.nodeid}\\n")
'''

#: For each ccdt command and each independent check, a fast-tier test (in tests/) that
#: runs it.
FAST_ESSENTIALS = {
    "ccdt run": "test_cli.py::test_run_json_prints_one_object_and_writes_files",
    "ccdt sweep": "test_sweep.py::test_cli_sweep_json_and_files",
    "ccdt tune": "test_tune.py::test_tune_cli_end_to_end_report_and_reproduction",
    "ccdt falsify": "test_falsify.py::test_the_cli_runs_a_tiny_search_end_to_end",
    "ccdt compare": "test_statistics.py::test_compare_over_seeds_reports_intervals_from_its_runs",
    "ccdt check": "test_check.py::test_cli_check_json",
    "ccdt show": "test_cli.py::test_show_prints_loadable_toml",
    "the NumPy transcription":
        "test_vector_field.py::test_vector_field_matches_numpy_transcription",
    "the scipy reference": "test_against_scipy.py::test_final_containment_error_matches_dop853[3s]",
    "the convergence verdict": "test_convergence.py::test_a_loose_tolerance_is_unconverged_not_ok",
    "a resume after a kill":
        "test_faults.py::test_one_sigkill_midway_then_resume_gives_every_run_once",
}


def _collected(tmp_path, *args):
    (tmp_path / "ccdt_tier_lister.py").write_text(LISTER)
    listing = tmp_path / "tiers.txt"
    env = dict(os.environ, CCDT_TIER_LIST=str(listing),
               PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-n", "0",
                           "-p", "no:cacheprovider", "-p", "ccdt_tier_lister", *args],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    rows = [line.split(" ", 1) for line in listing.read_text().splitlines()]
    return {nodeid: tier for tier, nodeid in rows}, done.stdout


def test_the_full_tier_holds_every_test_and_the_fast_tier_the_essentials(tmp_path):
    tiers, _ = _collected(tmp_path, "--full")
    fast = {n for n, tier in tiers.items() if tier == "fast"}
    slow = set(tiers) - fast
    assert len(tiers) >= 619, len(tiers)  # the suite's count before the tiers, at least
    assert slow, "the full tier adds nothing"
    # Every test file has a test in the fast tier.
    files = {p.relative_to(ROOT).as_posix() for p in (ROOT / "tests").glob("test_*.py")}
    assert files <= {n.split("::")[0] for n in fast}, files - {n.split("::")[0] for n in fast}
    for what, test in FAST_ESSENTIALS.items():
        nodeid = f"tests/{test}"
        matching = {n for n in tiers if n == nodeid or n.startswith(nodeid + "[")}
        assert matching, f"{what}: no test {nodeid}"
        assert matching <= fast, f"{what}: {nodeid} is not in the fast tier"


def test_without_full_the_slow_tier_is_deselected(tmp_path):
    tiers, out = _collected(tmp_path, "tests/test_faults.py")
    assert tiers and set(tiers.values()) == {"fast"}
    assert "deselected" in out.splitlines()[-1], out.splitlines()[-1]
