"""What reusing repeated twin-layer blocks saves in a two-layer sweep, in one run.

In a sweep of CPL-attack strengths on both layers (``sweeps/example2_fdi_strength.toml``:
9 FDI slopes x 32 seeds x 2 layers), the twin-layer runs of different strengths are the
same runs: no CPL attack reaches the twin layer. The engine takes a block that repeats an
earlier block run by run from that block's result (``BlockEngine.dispatch``). This script
runs the spec with that reuse and without it, in one process, alternating, and reports
the runs stored per second of solving (compile excluded), the runs reused, and whether
every stored number is the same (it must be: a reused block is what its solve gives).

Run:  python benchmarks/twin_reuse.py [SPEC.toml] [--block-size B] [--rounds K]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import jax

jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

from ccdt_jax import load_sweep_spec, run_sweep  # noqa: E402
from ccdt_jax._batch import _engine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("measured_ultimate_bound", "epsilon_measured_bound", "control_effort", "num_steps")


def _sweep(spec, reuse: bool):
    original = _engine.BlockEngine.__init__

    def init(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self._reuse = self._reuse and reuse

    _engine.BlockEngine.__init__ = init
    try:
        with tempfile.TemporaryDirectory() as out:
            result = run_sweep(spec, out, progress=False)
            return result.dataset.load(), result.stats
    finally:
        _engine.BlockEngine.__init__ = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", nargs="?",
                        default=str(ROOT / "sweeps" / "example2_fdi_strength.toml"))
    parser.add_argument("--block-size", type=int, help="default: the spec's")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    spec = load_sweep_spec(args.spec)
    if args.block_size:
        spec = spec.with_engine(block_size=args.block_size)
    print(f"{spec.name}: {spec.n_runs} runs, blocks of {spec.block_size}", flush=True)
    _sweep(spec, True)  # compile once, so that neither side pays for it
    rates = {True: [], False: []}
    datasets = {}
    for _ in range(args.rounds):
        for reuse in (True, False):
            ds, stats = _sweep(spec, reuse)
            # Runs stored per second of solving (compile excluded): reused ones count.
            rates[reuse].append(stats["trajectories_per_s"])
            datasets[reuse] = ds
            print(f"  reuse {'on ' if reuse else 'off'}: {rates[reuse][-1]:.2f} runs/s, "
                  f"{stats['reused_runs']} runs reused", flush=True)
    same = all(np.array_equal(datasets[True][k].values, datasets[False][k].values,
                              equal_nan=True) for k in KEYS)
    on, off = np.median(rates[True]), np.median(rates[False])
    print(f"reuse on {on:.2f} runs/s, off {off:.2f} runs/s, ratio {on / off:.2f}; "
          f"stored numbers identical: {same}")


if __name__ == "__main__":
    main()
