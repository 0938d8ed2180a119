site_name: ccdt_jax
site_description: >-
  A JAX batch simulator for resilient output containment of heterogeneous multi-agent
  systems under composite attacks (the digital-twin, double-layer scheme).
repo_name: ccdt_jax
strict: true
docs_dir: docs
site_dir: site

theme:
  name: material
  font: false  # system fonts: the site makes no request outside itself
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.suggest
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle: { icon: material/brightness-7, name: Dark mode }
    - scheme: slate
      toggle: { icon: material/brightness-4, name: Light mode }

# The API page is written from ccdt_jax/__init__.pyi at build time, the notebooks are
# taken from notebooks/ (see docs/_hooks.py): the public map and the notebooks have one
# copy each.
hooks:
  - docs/_hooks.py

plugins:
  - search
  # The notebooks run when the site is built (about 1.5 minutes on 2 cores), so their
  # figures are on the pages; an error in one fails the build.
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      include: ["*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            show_if_no_docstring: false
            heading_level: 3

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc: { permalink: true }
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details
  - pymdownx.arithmatex: { generic: true }

extra_css:
  - stylesheets/extra.css

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

exclude_docs: |
  _hooks.py
  __pycache__/

not_in_nav: |
  /benchmarks/*
  /figures/*

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Commands:
      - ccdt run: commands/run.md
      - ccdt sweep: commands/sweep.md
      - ccdt tune: commands/tune.md
      - ccdt compare: commands/compare.md
      - ccdt check: commands/check.md
      - ccdt falsify: commands/falsify.md
  - Scenario and spec formats: formats.md
  - What the examples show: examples.md
  - Notebooks:
      - DoS conditions: notebooks/01_dos_conditions.ipynb
      - Conditions against simulation: notebooks/02_conditions_vs_simulation.ipynb
      - The paper's figures: notebooks/03_paper_figures.ipynb
  - Python API: api.md
  - How a sweep is integrated: sweep-integration.md
  - Accuracy and long horizons: accuracy.md
  - What the paper leaves open: paper-open.md
  - Benchmarks: benchmarks.md
  - Developer notes: developer.md
