"""The throughput figures of the README and docs/benchmarks.md are what `benchmarks/all.py`
measured: every marked block is the rendering of docs/benchmarks/all.json, and every
measurement there names one committed revision (no timing is asserted)."""

import importlib.util
import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _all_py():
    spec = importlib.util.spec_from_file_location("benchmarks_all", ROOT / "benchmarks" / "all.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ALL = _all_py()
SAVED = json.loads(ALL.RESULTS.read_text())


@pytest.mark.parametrize("path", ALL.DOCUMENTS, ids=lambda p: p.name)
def test_every_marked_block_is_the_rendering_of_the_saved_measurements(path):
    text = path.read_text()
    assert ALL._BLOCK.search(text), f"{path.name} has no <!-- all.py:NAME --> block"
    assert ALL.rendered(text, SAVED) == text, (
        f"{path.name} differs from what benchmarks/all.py renders of docs/benchmarks/all.json: "
        "run python benchmarks/all.py --render")


def test_every_block_has_its_measurement_and_every_measurement_is_rendered():
    names = {m["name"] for path in ALL.DOCUMENTS for m in ALL._BLOCK.finditer(path.read_text())}
    assert names == set(ALL.RENDERERS), names ^ set(ALL.RENDERERS)
    assert set(SAVED["results"]) == set(ALL.MEASUREMENTS) == set(SAVED["measured"])


def test_the_figures_were_measured_at_one_committed_revision():
    revisions = {m["revision"] for m in SAVED["measured"].values()}
    assert len(revisions) == 1, revisions
    (rev,) = revisions
    assert "+dirty" not in rev
    known = subprocess.run(["git", "cat-file", "-e", f"{rev}^{{commit}}"], cwd=ROOT,
                           capture_output=True)
    if known.returncode != 0 and not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    assert known.returncode == 0, f"{rev} is not a commit of this repository"


def test_the_renderers_refuse_an_unknown_block():
    with pytest.raises(KeyError, match="no renderer"):
        ALL.rendered("<!-- all.py:nothing -->\nold\n<!-- /all.py -->", SAVED)
