"""Every public name is documented for the API pages: its arguments, its returns, its fields.

The docs site (``mkdocs build --strict``) renders these docstrings (Google style); this test
checks, without building the site, that nothing public is left undocumented.
"""

import ast
import dataclasses
import functools
import inspect
import re
from pathlib import Path

import pytest

import ccdt_jax as cj

PACKAGE = Path(cj.__file__).parent
SECTION = re.compile(r"^(\s*)(Args|Returns|Yields|Raises|Attributes|Examples?|Notes?):\s*$")


def _sections(doc: str) -> dict[str, list[str]]:
    """Google-style sections of a docstring: name → the entry names it documents."""
    lines = inspect.cleandoc(doc).splitlines()
    found: dict[str, list[str]] = {}
    current = None
    for line in lines:
        match = SECTION.match(line)
        if match:
            current = found.setdefault(match.group(2), [])
            continue
        if current is None:
            continue
        if line and not line.startswith(" "):  # the section ended
            current = None
            continue
        entry = re.match(r"^ {4}(\*{0,2}[A-Za-z_][A-Za-z0-9_]*)\s*(\([^)]*\))?:", line)
        if entry:
            current.append(entry.group(1).lstrip("*"))
    return found


def _own_doc(function) -> str:
    return inspect.getdoc(inspect.unwrap(function)) or ""


def _fields(cls) -> list[str]:
    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")]
    return []


def _parameters(function) -> list[str]:
    signature = inspect.signature(inspect.unwrap(function))
    return [name for name in signature.parameters if name not in ("self", "cls")]


def _returns_something(function) -> bool:
    annotation = inspect.signature(inspect.unwrap(function)).return_annotation
    return annotation not in (None, "None", inspect.Signature.empty)


NAMES = sorted(cj.__all__)
CALLABLES = [n for n in NAMES if inspect.isfunction(inspect.unwrap(getattr(cj, n)))]
CLASSES = [n for n in NAMES if inspect.isclass(getattr(cj, n))]
CONSTANTS = [n for n in NAMES if n not in CALLABLES and n not in CLASSES]


@pytest.mark.parametrize("name", CALLABLES)
def test_a_public_function_documents_every_argument_and_its_return(name):
    function = getattr(cj, name)
    doc = _own_doc(function)
    assert doc, f"{name} has no docstring"
    sections = _sections(doc)
    parameters = _parameters(function)
    if parameters:
        documented = set(sections.get("Args", []))
        missing = [p for p in parameters if p not in documented]
        assert not missing, f"{name}: Args does not document {missing}"
    if _returns_something(function):
        assert "Returns" in sections or "Yields" in sections, f"{name}: no Returns section"


@pytest.mark.parametrize("name", CLASSES)
def test_a_public_class_documents_every_field(name):
    cls = getattr(cj, name)
    doc = cls.__dict__.get("__doc__") or ""
    assert doc.strip(), f"{name} has no docstring of its own"
    fields = _fields(cls)
    if fields:
        sections = _sections(doc)
        documented = set(sections.get("Attributes", [])) | set(sections.get("Args", []))
        missing = [f for f in fields if f not in documented]
        assert not missing, f"{name}: Attributes does not document {missing}"


@functools.cache
def _documented_assignments() -> dict[str, str]:
    """Module-level ``NAME = ...`` statements followed by a string: griffe's attribute docs."""
    found = {}
    for path in PACKAGE.rglob("*.py"):
        body = ast.parse(path.read_text()).body
        for node, after in zip(body, body[1:]):
            targets = node.targets if isinstance(node, ast.Assign) else (
                [node.target] if isinstance(node, ast.AnnAssign) else [])
            is_doc = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) \
                and isinstance(after.value.value, str)
            for target in targets:
                if isinstance(target, ast.Name) and is_doc:
                    found[target.id] = after.value.value
    return found


@pytest.mark.parametrize("name", CONSTANTS)
def test_a_public_constant_has_a_docstring_where_it_is_defined(name):
    assert _documented_assignments().get(name, "").strip(), (
        f"{name}: its assignment is not followed by a docstring")


def test_the_api_page_lists_every_public_name():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "docs_hooks", PACKAGE.parent / "docs" / "_hooks.py")
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("the docs extra is not installed (pip install -e '.[docs]')")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    listed = [name for _, names in hooks.public_groups() for name in names]
    assert sorted(listed) == sorted(cj.__all__)
    assert len(listed) == len(set(listed))


def test_the_docs_show_set_as_a_person_types_it():
    """Issue 32, defect 16: `--set coordinates='"error"'` where `--set coordinates=error`
    works: a bare word after = is read as a string."""
    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
    quoted = re.compile(r"--set [\w.*-]+='\"[A-Za-z_]+\"'")
    found = [f"{p.name}: {m.group(0)}" for p in pages for m in quoted.finditer(p.read_text())]
    assert not found, found
    from ccdt_jax._scenario import load_scenario

    assert load_scenario("example1", ["coordinates=error"]).simulation.coordinates == "error"
