"""The ``tankcar`` command line.

Each subcommand lives in its own module ``tankcar_sim.cli.<name>_cmd`` with a
``register(subparsers)`` function that adds its parser and sets ``func``
(a callable taking the parsed ``argparse.Namespace`` and returning an exit
code). Errors are printed as one line, ``tankcar: error: ...``; ``--debug``
shows the traceback instead.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ['SUBCOMMANDS', 'build_parser', 'main', 'common', 'export_cmd', 'graph_cmd', 'lqr_cmd',
           'model_cmd', 'montecarlo_cmd', 'report_cmd', 'simulate_cmd', 'track_cmd']

#: Subcommand modules in the order ``--help`` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    'model', 'track', 'lqr', 'simulate', 'graph', 'report', 'export', 'montecarlo', 'estop',
    'conformance')


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog='tankcar',
        description='Partially filled railway tank car with LQR active suspension '
                    '(Feizi & Rezvani 2014): model, track, controller design, '
                    'simulation, ROS 2 graph and analysis.')
    parser.add_argument('--debug', action='store_true', help='show tracebacks on errors')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f'tankcar_sim.cli.{name}_cmd')
        except ModuleNotFoundError as exc:
            if exc.name != f'tankcar_sim.cli.{name}_cmd':
                raise
            continue  # subcommand not part of this build
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tankcar`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, 'func', None):
        parser.print_help()
        return 2
    from tankcar_ros.blas import limit_blas_threads
    limit_blas_threads(1)   # the step loops' products are small: BLAS threads only cost (tankcar_ros.blas)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print('tankcar: interrupted', file=sys.stderr)
        return 130
    except Exception as exc:  # one clear line for users; --debug for developers
        if args.debug:
            raise
        message = str(exc) or exc.__class__.__name__
        if isinstance(exc, KeyError) and len(exc.args) == 1:
            message = str(exc.args[0])
        print(f'tankcar: error: {message}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
