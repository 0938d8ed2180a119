"""The notebooks run, at a reduced size, so that they never rot."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 3


@pytest.mark.parametrize("path", [path if path.stem.startswith("01_") else
                                  pytest.param(path, marks=pytest.mark.slow)
                                  for path in NOTEBOOKS], ids=lambda p: p.stem)
def test_notebook_executes(path, monkeypatch, tmp_path):
    book = nbformat.read(path, as_version=4)
    assert all(not cell.get("outputs") for cell in book.cells if cell.cell_type == "code"), \
        "notebooks are stored without outputs"
    monkeypatch.setenv("CCDT_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAX_NUM_CPU_DEVICES", "2")
    NotebookClient(book, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for cell in book.cells for o in cell.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_use_public_names_only(path):
    """A reader copies a notebook's imports: every ccdt_jax name it uses is public (in
    ``ccdt_jax.__all__``), none from a private module."""
    import ast

    import ccdt_jax

    public = set(ccdt_jax.__all__)
    book = nbformat.read(path, as_version=4)
    used = []
    for cell in book.cells:
        if cell.cell_type != "code":
            continue
        source = "\n".join(line for line in cell.source.splitlines()
                           if not line.lstrip().startswith(("%", "!")))
        aliases = {"ccdt_jax"}
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "ccdt_jax":
                        assert alias.name == "ccdt_jax", f"{path.name}: import {alias.name}"
                        aliases.add(alias.asname or alias.name)
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ccdt_jax"):
                assert node.module == "ccdt_jax", f"{path.name}: from {node.module} import"
                used += [alias.name for alias in node.names]
        for node in ast.walk(ast.parse(source)):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases):
                used.append(node.attr)
    assert used, f"{path.name} uses no ccdt_jax name"
    private = sorted(set(used) - public)
    assert not private, f"{path.name} uses names outside ccdt_jax.__all__: {private}"
