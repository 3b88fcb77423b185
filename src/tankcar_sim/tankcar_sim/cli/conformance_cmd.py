"""``tankcar conformance``: check an actuator driver against the contract of docs/interfaces.md.

Examples::

    tankcar conformance --out runs/conf                      # the project's own actuator
    tankcar conformance --driver "python examples/external_actuator.py" --out runs/conf
    tankcar conformance --driver "./my_rig_driver" --tolerance 500 --mode realtime --out runs/rig

The driver is started once per mode with ``--ros-args --params-file FILE``
appended (the actuator parameters); the check plays plant and controller
and prints a pass/fail table (also ``OUT/conformance.json``). Exit status 0
when every check passed, 1 otherwise.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

__all__ = ['register', 'run']


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``conformance`` subcommand."""
    p = subparsers.add_parser(
        'conformance', help='check an actuator driver against the actuator contract',
        description='Start the driver, play plant and controller against it in lockstep and '
                    'realtime, and print a pass/fail table: answers, fields, limits, reference '
                    'jack model, watchdog, bad input, latching e-stop, diagnostics, clean exit.')
    p.add_argument('--driver', default=None,
                   help='driver command line (shell words; default: the project\'s actuator node)')
    p.add_argument('--out', required=True, type=Path, help='output directory (logs, params, JSON)')
    p.add_argument('--mode', default='both', choices=['lockstep', 'realtime', 'both'],
                   help='modes to check (default both)')
    p.add_argument('--jack', type=Path, default=None, help='jack parameter YAML (default: packaged)')
    p.add_argument('--tolerance', type=float, default=0.0,
                   help='N an answer may differ from the reference jack model (default 0: bit for bit)')
    p.add_argument('--watchdog-timeout', type=float, default=0.0,
                   help='driver watchdog timeout, s (default: 2 lockstep, 0.05 realtime)')
    p.add_argument('--node-name', default='actuator', help='ROS node name of the driver')
    p.add_argument('--startup-timeout', type=float, default=60.0,
                   help='seconds for the driver to join (default 60)')
    p.add_argument('--lockstep-steps', type=int, default=300, help='steps of the lockstep answers phase')
    p.add_argument('--realtime-steps', type=int, default=2000, help='steps of the realtime answers phase')
    p.add_argument('--max-superseded', type=float, default=0.05, metavar='SHARE',
                   help='share of realtime states a driver that fell behind may leave superseded '
                        '(default 0.05; a rig on isolated cores: 0)')
    p.add_argument('--rt-priority', type=int, default=None, metavar='N',
                   help='SCHED_FIFO priority of driver and check in realtime (default 20 when allowed)')
    p.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: inherited)')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``tankcar conformance``; print the table, return 0 if all passed."""
    import os

    from tankcar_sim.graph.conformance import (ConformanceConfig, default_driver, format_table,
                                               run_conformance)
    driver = shlex.split(args.driver) if args.driver else default_driver()
    env = None
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            raise ValueError(f'--domain-id must be in 0..232, got {args.domain_id}')
        env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id))
    config = ConformanceConfig(
        driver=driver, out=args.out,
        modes=('lockstep', 'realtime') if args.mode == 'both' else (args.mode,),
        jack=args.jack, watchdog_timeout=args.watchdog_timeout, tolerance=args.tolerance,
        node_name=args.node_name, startup_timeout=args.startup_timeout,
        lockstep_steps=args.lockstep_steps, realtime_steps=args.realtime_steps, env=env,
        rt_priority=args.rt_priority, max_superseded=args.max_superseded)
    checks = run_conformance(config, progress=lambda text: print(text, file=sys.stderr, flush=True))
    print(f'driver: {shlex.join(driver)}')
    print(format_table(checks))
    return 0 if all(c.passed for c in checks) else 1
