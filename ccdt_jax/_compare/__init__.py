"""``ccdt compare``: the twin-layer scheme against a single-layer baseline under attack.

- ``_presets``: the named CPL attacks and their default strengths.
- ``_compare``: both layers' runs and the JSON summary; ``_figures``: the figures.
"""

from ._compare import CompareResult as CompareResult, compare as compare
from ._figures import plot_compare as plot_compare
from ._presets import ATTACKS as ATTACKS, with_attack as with_attack
