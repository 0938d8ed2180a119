"""MkDocs hooks: the pages that are written from the code, so that each fact has one copy.

- ``api.md``: the ``<!-- public-map -->`` marker is replaced by one mkdocstrings block per
  public name of ``ccdt_jax/__init__.pyi``, under that file's own group comments. A name
  added to the public map is on the API page without editing the docs, and the build
  fails if a name has no entry on the rendered page.
- ``notebooks/*.ipynb``: the project's notebooks, taken from ``notebooks/`` (rendered by
  mkdocs-jupyter), not copied into ``docs/``.
"""

from __future__ import annotations

import ast
import logging
import os
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent
PUBLIC_MAP = ROOT / "ccdt_jax" / "__init__.pyi"
MARKER = "<!-- public-map -->"
# A warning under "mkdocs." fails `mkdocs build --strict`.
log = logging.getLogger("mkdocs.hooks.ccdt_jax")


def public_groups(stub: Path = PUBLIC_MAP) -> list[tuple[str, list[str]]]:
    """The public map's groups: ``(heading comment, [public names])`` in file order."""
    text = stub.read_text()
    lines = text.splitlines()
    groups: list[tuple[str, list[str]]] = []
    heading = "Other names"
    for node in ast.parse(text).body:
        if not isinstance(node, ast.ImportFrom):
            continue
        comment = lines[node.lineno - 2].strip() if node.lineno >= 2 else ""
        if comment.startswith("#"):
            heading = comment.lstrip("# ").strip()
        names = [alias.asname or alias.name for alias in node.names]
        if groups and groups[-1][0] == heading:
            groups[-1][1].extend(names)
        else:
            groups.append((heading, names))
    return groups


def api_markdown() -> str:
    blocks = []
    for heading, names in public_groups():
        blocks.append(f"## {heading}\n")
        blocks.extend(f"::: ccdt_jax.{name}\n" for name in names)
    return "\n".join(blocks)


def on_config(config):
    # The notebooks' kernels inherit this environment: draw their figures inline even
    # where MPLBACKEND=Agg is set for the rest of the process (as .ci/run sets it).
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    return config


@event_priority(100)  # before mkdocs-jupyter looks at the files
def on_files(files: Files, config) -> Files:
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        files.append(
            File(
                f"notebooks/{notebook.name}",
                src_dir=str(ROOT),
                dest_dir=config["site_dir"],
                use_directory_urls=config["use_directory_urls"],
            )
        )
    return files


def on_page_markdown(markdown: str, page, config, files) -> str:
    if page.file.src_uri == "api.md":
        return markdown.replace(MARKER, api_markdown())
    return markdown


def on_post_page(output: str, page, config) -> str:
    """Fail the strict build if a public name has no entry on the rendered API page (a
    name without a docstring is silently skipped by mkdocstrings)."""
    if page.file.src_uri == "api.md":
        missing = [name for _, names in public_groups() for name in names
                   if f'id="ccdt_jax.{name}"' not in output]
        if missing:
            log.warning("the API page has no entry for %s", ", ".join(missing))
    return output
