"""``ccdt compare``: the twin-layer scheme against a single-layer baseline under attack.

The named CPL attacks and their default strengths are scenario presets
(``ccdt_jax._scenario._presets``), which sweeps use too.

- ``_compare``: both layers' runs and the JSON summary; ``_figures``: the figures.
"""

from ._compare import CompareResult as CompareResult, compare as compare

# ``_figures`` (matplotlib) is imported by CompareResult.save when it draws.
