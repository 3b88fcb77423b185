"""Run every benchmark (``benchmarks/bench_*.py``), print the figures, write JSON.

Each module has ``run() -> dict`` returning JSON-able figures, including
ratios against an alternative measured in the same run. Results go to
``benchmarks/results/<name>.json`` and ``benchmarks/results/all.json``.
Usage: ``python benchmarks/run.py [NAME ...]`` (default: all).
"""
from __future__ import annotations

import importlib.util
import json
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / 'results'


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def main(argv: list[str]) -> int:
    wanted = set(argv)
    RESULTS.mkdir(exist_ok=True)
    # a run of some benchmarks keeps the others' figures from earlier runs in all.json
    everything: dict[str, object] = {}
    if wanted and (RESULTS / 'all.json').is_file():
        try:
            everything = dict(json.loads((RESULTS / 'all.json').read_text()))
        except (OSError, ValueError):
            everything = {}
    everything |= {
        'machine': {'python': platform.python_version(), 'platform': platform.platform(),
                    'cpus': __import__('os').cpu_count()},
        'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
    }
    failed = []
    for path in sorted(HERE.glob('bench_*.py')):
        name = path.stem.removeprefix('bench_')
        if wanted and name not in wanted:
            continue
        print(f'== {name}', flush=True)
        t0 = time.perf_counter()
        try:
            figures = _load(path).run()
        except Exception:  # one broken benchmark must not hide the others
            traceback.print_exc()
            failed.append(name)
            continue
        figures['_wall_s'] = round(time.perf_counter() - t0, 3)
        everything[name] = figures
        (RESULTS / f'{name}.json').write_text(json.dumps(figures, indent=2, default=float))
        for key, value in figures.items():
            print(f'  {key}: {value}')
    (RESULTS / 'all.json').write_text(json.dumps(everything, indent=2, default=float))
    print(f'wrote {RESULTS / "all.json"}')
    if failed:
        print(f'benchmarks failed: {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
