"""Falsification: search the attacks that the paper's assumptions allow for the worst
case (``ccdt falsify``). A driver beside the sweep engine and the tuner: it adds no
physics."""

from ._admissible import DoSBounds as DoSBounds, dos_bounds as dos_bounds
from ._falsify import check_falsify_spec as check_falsify_spec, falsify as falsify
from ._result import FalsifyResult as FalsifyResult
from ._spec import FalsifySpec as FalsifySpec, load_falsify_spec as load_falsify_spec
