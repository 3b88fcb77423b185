"""``tankcar montecarlo``: runs of a list of cars over many track realizations.

See ``docs/montecarlo.md``. Exit codes: 0 = study complete, 1 = a batch
failed after all retries (listed in summary.json) or invalid input,
130 = interrupted (stored batches are kept; rerun with ``--resume``).
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from tankcar_sim.cli.common import add_track_input_args, add_vehicle_preset_arg, track_input_from_args

from tankcar_sim.montecarlo.study import (
    DEFAULT_YQ_LIMIT, GAIN_MODES, SCENARIOS, YQ_QUANTITY, Engine, MonteCarloError, PaperEngine,
    StudyConfig, run_study)

__all__ = ['register', 'parse_faults', 'config_from_args', 'run']

#: Quantities echoed on stdout at the end (the full set is in summary.json).
_ECHO = ('wheelset1_lateral', 'bogie1_lateral', 'body_roll', 'pendulum_angle', YQ_QUANTITY)


def register(subparsers: Any) -> None:
    """Add the ``montecarlo`` subcommand to ``subparsers``."""
    p = subparsers.add_parser(
        'montecarlo', help='Monte Carlo study over track realizations, speeds and fills',
        description='Run the scenario for each car of --controller for N track realizations per case '
                    '(case = speed x fill) on a Dask cluster (embedded local cluster on '
                    '127.0.0.1 by default) and write distributions of the peak quantities, '
                    'Y/Q exceedance probabilities and figures to --out.')
    p.add_argument('--scenario', default='paper', choices=SCENARIOS, help='scenario (default paper)')
    p.add_argument('--runs', type=int, required=True, metavar='N', help='realizations per case')
    from tankcar_sim.control.cars import car_names
    p.add_argument('--controller', default='passive,lqr', metavar='CAR[,CAR...]',
                   help=f'cars, named by their controller, any subset of {",".join(car_names())} '
                        '(default: passive,lqr); passive and static gains (lqr) run on a fast batch '
                        'engine (the linear contact\'s, or the nonlinear contact\'s when it takes one '
                        'sub-step, as in the paper preset); lqg and skyhook, and every car when the '
                        'nonlinear contact takes more sub-steps (as in y25), run on the reference loop '
                        'vectorised over realizations, realization k measuring the '
                        'sensors with its own seed; reductions are relative to the passive car when it '
                        'is included')
    p.add_argument('--seed', type=int, default=0, metavar='S',
                   help='track seed; realization k is the track drawn from (S, k) (default 0)')
    p.add_argument('--speeds', type=float, nargs='+', default=[40.0], metavar='KMH',
                   help='speeds in km/h (default 40)')
    p.add_argument('--fills', type=float, nargs='+', default=[0.5], metavar='F',
                   help='tank fill fractions in (0, 1) (default 0.5)')
    p.add_argument('--gain', choices=GAIN_MODES, default='per-case',
                   help="'per-case': LQR designed for every speed x fill (default); "
                        "'nominal': one gain designed at --nominal-speed/--nominal-fill used in all cases")
    p.add_argument('--nominal-speed', type=float, default=40.0, metavar='KMH',
                   help='speed of the nominal design case (default 40)')
    p.add_argument('--nominal-fill', type=float, default=0.5, metavar='F',
                   help='fill of the nominal design case (default 0.5)')
    p.add_argument('--duration', type=float, default=None, metavar='S',
                   help="simulated time per run in s (default: the scenario's, through the main curve)")
    p.add_argument('--dt', type=float, default=1e-3, metavar='S', help='time step in s (default 0.001)')
    p.add_argument('--yq-limit', type=float, default=DEFAULT_YQ_LIMIT, metavar='L',
                   help=f'Y/Q limit for the exceedance probability (default {DEFAULT_YQ_LIMIT})')
    p.add_argument('--params', default=None, metavar='FILE',
                   help='vehicle parameter YAML (default: packaged paper preset)')
    add_vehicle_preset_arg(p)
    add_track_input_args(p)
    p.add_argument('--set', dest='overrides', action='append', default=[], metavar='KEY=VALUE',
                   help='override a vehicle parameter (repeatable)')
    where = p.add_mutually_exclusive_group()
    where.add_argument('--workers', type=int, default=None, metavar='N',
                       help='local Dask worker processes (default: CPU count)')
    where.add_argument('--scheduler', default=None, metavar='ADDRESS',
                       help='attach to an existing Dask scheduler, e.g. tcp://10.0.0.5:8786')
    p.add_argument('--connect-timeout', type=float, default=10.0, metavar='S',
                   help='seconds to wait for --scheduler (default 10)')
    p.add_argument('--batch-size', type=int, default=25, metavar='B',
                   help='realizations per task (default 25; results do not depend on it)')
    p.add_argument('--lanes', type=int, default=25, metavar='L',
                   help='realizations per engine call (default 25); fixed per study so results '
                        'are bit-identical for every batch size; keep --batch-size a multiple')
    p.add_argument('--retries', type=int, default=2, metavar='R',
                   help='resubmissions of a failed batch (default 2)')
    p.add_argument('--resume', action='store_true',
                   help='continue the study stored in --out (its settings must match)')
    p.add_argument('--dashboard', action='store_true',
                   help='serve the local cluster dashboard on 127.0.0.1:8787')
    p.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--out', required=True, metavar='DIR', help='study directory')
    # Drills only: make batch (case, first realization) fail its first N attempts.
    p.add_argument('--inject-fault', action='append', default=[], metavar='CASE:FIRST[:N]',
                   help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def parse_faults(items: list[str]) -> dict[tuple[int, int], int]:
    """Parse ``CASE:FIRST[:N]`` fault specs (N failing attempts, default: always).

    Raises:
        MonteCarloError: malformed item (named in the message).
    """
    out = {}
    for item in items:
        parts = item.split(':')
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            case, first = int(parts[0]), int(parts[1])
            n = int(parts[2]) if len(parts) == 3 else 1_000_000
        except ValueError:
            raise MonteCarloError(f'bad --inject-fault {item!r}; expected CASE:FIRST[:N]') from None
        out[(case, first)] = n
    return out


def _params_path(args: argparse.Namespace) -> str | None:
    from tankcar_sim.cli.common import params_path_from_args
    path = params_path_from_args(args)
    return None if path is None else str(path)


def config_from_args(args: argparse.Namespace) -> StudyConfig:
    """Build the :class:`StudyConfig` from parsed arguments (validated by the config).

    Raises:
        MonteCarloError: an invalid value (the message names it).
    """
    overrides: dict[str, Any] = {}
    if args.overrides:
        from tankcar_sim.vehicle.params import parse_overrides
        overrides = parse_overrides(args.overrides)
    return StudyConfig(
        runs=args.runs, seed=args.seed, speeds_kmh=tuple(args.speeds), fills=tuple(args.fills),
        scenario=args.scenario, cars=args.controller, gain=args.gain, duration=args.duration, dt=args.dt,
        yq_limit=args.yq_limit, params_path=_params_path(args), overrides=tuple(overrides.items()),
        track_input=tuple(track_input_from_args(args).items()),
        nominal_speed_kmh=args.nominal_speed, nominal_fill=args.nominal_fill,
        batch_size=args.batch_size, retries=args.retries)


def run(args: argparse.Namespace, engine: Engine | None = None) -> int:
    """Run the study described by ``args``; print a short table; return the exit code.

    Args:
        args: parsed ``tankcar montecarlo`` arguments.
        engine: simulator (default :class:`PaperEngine` with ``--lanes``); tests
            pass another engine here.

    Returns:
        0 if complete, 1 if some batch finally failed.
    """
    config = config_from_args(args)
    if engine is None:
        engine = PaperEngine(lanes=args.lanes)
    lanes = getattr(engine, 'lanes', 1)
    if config.batch_size % lanes and not args.quiet:
        print(f'montecarlo: note: --batch-size {config.batch_size} is not a multiple of --lanes '
              f'{lanes}; partial groups are recomputed', file=sys.stderr)
    if args.connect_timeout <= 0:
        raise MonteCarloError(f'--connect-timeout must be > 0 s, got {args.connect_timeout!r}')
    outcome = run_study(
        config, args.out, engine=engine, workers=args.workers, scheduler=args.scheduler,
        resume=args.resume, dashboard=args.dashboard, connect_timeout=args.connect_timeout,
        faults=parse_faults(args.inject_fault), figures=not args.no_figures,
        progress=None if args.quiet else sys.stderr)
    summary = outcome.summary or {}
    units = summary.get('units', {})
    print(f'study {args.out}: {len(config.cases)} case(s) x {config.runs} runs, '
          f'{outcome.new_batches} new batches, {outcome.runs_per_second:.2f} runs/s')
    for case in summary.get('cases', []):
        print(f"case {case['case']} ({case['label']}): {case['n_runs']} runs")
        for q in _ECHO:
            stats = case.get('quantities', {}).get(q)
            if stats is None:
                continue
            cars = case.get('cars', [])
            reds = stats.get('reduction_percent', {})
            print(f"  {q:<20} P95 " + ' '.join(f"{c} {_g(stats[c]['p95'])}" for c in cars)
                  + f" {units.get(q, '')}"
                  + ''.join(f"   median reduction {c} {_g(r['p50'])} %" for c, r in reds.items()))
        yq = case.get('yq_exceedance')
        if yq:
            print(f"  P(Y/Q > {yq['limit']:g}): "
                  + ' '.join(f"{c} {_g(yq[c]['probability'])}" for c in case.get('cars', [])))
    if outcome.failures:
        for f in outcome.failures:
            print(f"montecarlo: FAILED case {f['case']} realizations {f['first']}-{f['last']} "
                  f"after {f['attempts']} attempts: {f['error']}", file=sys.stderr)
        print(f'montecarlo: {len(outcome.failures)} batch(es) failed; the summary is incomplete; '
              f'rerun with --resume to retry them', file=sys.stderr)
        return 1
    return 0


def _g(value: Any) -> str:
    return 'n/a' if value is None else f'{value:.4g}'
