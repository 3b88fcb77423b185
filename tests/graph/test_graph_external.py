"""Hardware in the loop (issue 19): an external actuator, the named-node handshake, the conformance check.

The example driver (``examples/external_actuator.py``: rclpy and standard
messages only) joins the graph through ``--external actuator`` and must
give the same run as the project's own actuator, bit for bit, in lockstep.
The conformance check passes it and the project's actuator in both modes,
and fails a driver with the mistakes the issue reports.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from rosutil import SCRIPTS, probe_node

from tankcar_sim.graph.runner import GraphConfig, GraphError, run_graph, trajectory_from_bag

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / 'examples' / 'external_actuator.py'
BROKEN = Path(__file__).resolve().parent / 'scripts' / 'broken_actuator.py'
DURATION = 0.5  # s: 501 states, the jacks active from step 0


def _join_with(ros_processes, script: Path, started: list):
    def join(info):
        # as the runner prints it: at the chain's priority in realtime
        argv = info.prefix('actuator') + [sys.executable, str(script), '--ros-args',
                                          '--params-file', str(info.params_files['actuator'])]
        started.append(ros_processes.start(argv, name='external_actuator', env=dict(info.env)))
    return join


def test_example_driver_through_external_actuator_equals_own_actuator(ros_env, ros_processes,
                                                                      tmp_path):
    own = run_graph(GraphConfig(out=tmp_path / 'own', duration=DURATION, env=ros_env))
    started: list = []
    config = GraphConfig(out=tmp_path / 'ext', duration=DURATION, env=ros_env,
                         gains=own.plan.gains_path, external=('actuator',), external_timeout=60)
    ext = run_graph(config, join=_join_with(ros_processes, EXAMPLE, started))
    assert len(started) == 1 and started[0].alive()  # the runner leaves it to its owner
    assert 'actuator' not in ext.exit_codes and ext.exit_codes['plant'] == 0
    summary = ext.summary()
    assert summary['external'] == {'actuator': {
        'node_name': 'actuator', 'params_file': str(ext.plan.params_files['actuator']),
        'stats': False}}  # stats are read once the external node has exited: not yet
    dt = own.plan.scenario.dt
    a, b = trajectory_from_bag(own.bag_path, dt), trajectory_from_bag(ext.bag_path, dt)
    assert b.meta['missing'] == {'state': 0, 'jack_command': 0, 'jack_force': 0, 'track': 0}
    assert np.max(np.abs(a.u_applied)) > 100.0  # the jacks work: not a vacuous comparison
    for name in ('x', 'u_command', 'u_applied'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name  # bit for bit
    log = (ext.plan.out / 'logs' / 'plant.log').read_text()
    assert 'waiting for the nodes actuator, controller, recorder, track' in log


def test_plant_waits_for_the_named_actuator_and_says_so_a_monitor_does_not_count(
        ros_env, ros_processes, tmp_path):
    from sensor_msgs.msg import JointState
    with probe_node('state_monitor') as (node, _executor):
        # an extra reader of /tankcar/state: with the old subscriber count the
        # plant started here and state 0 was never answered
        node.create_subscription(JointState, '/tankcar/state', lambda _m: None, 10)
        config = GraphConfig(out=tmp_path / 'run', duration=DURATION, env=ros_env,
                             external=('actuator=my_driver',), external_timeout=7.0)
        with pytest.raises(GraphError) as err:
            run_graph(config, join=lambda info: None)
    text = str(err.value)
    assert "external node(s) actuator ('my_driver') did not join within 7 s" in text
    assert 'node my_driver (subscription on /tankcar/state)' in text
    log = (tmp_path / 'run' / 'logs' / 'plant.log').read_text()
    assert 'still waiting after' in log and 'node my_driver (publisher on /tankcar/jack_force)' in log
    assert 'graph connected' not in log


def test_example_driver_through_external_actuator_in_realtime(ros_env, ros_processes, tmp_path):
    started: list = []
    config = GraphConfig(out=tmp_path / 'rt', mode='realtime', duration=1.0, env=ros_env,
                         external=('actuator',), external_timeout=60)
    result = run_graph(config, join=_join_with(ros_processes, EXAMPLE, started))
    loop = result.stats['plant']['loop']
    assert loop['states_published'] == result.plan.scenario.n_steps + 1
    # Realtime: every state is answered, or counted late or lost. A driver that falls behind on a
    # busy machine answers the newest state and the ones it overtook count as lost (the supersede
    # rule, docs/interfaces.md); none lost needs the isolated cores of a rig (docs/safety.md).
    # The bound is the share the conformance check allows by default (3.8 % seen beside a hog).
    from tankcar_sim.graph.conformance import ConformanceConfig
    share = ConformanceConfig.__dataclass_fields__['max_superseded'].default
    assert loop['answers_lost'] <= share * loop['states_published'], loop


def _conformance(tmp_path, ros_env, driver, **kwargs):
    from tankcar_sim.graph.conformance import ConformanceConfig, format_table, run_conformance
    checks = run_conformance(ConformanceConfig(driver=driver, out=tmp_path, env=ros_env,
                                               lockstep_steps=200, realtime_steps=1000, **kwargs))
    return {(c.name, c.mode): c for c in checks}, format_table(checks)


@pytest.mark.parametrize('which', ['example', 'own'])
def test_conformance_check_passes_the_example_and_the_project_actuator(which, ros_env, tmp_path):
    from tankcar_sim.graph.conformance import default_driver
    driver = [sys.executable, str(EXAMPLE)] if which == 'example' else default_driver()
    checks, table = _conformance(tmp_path, ros_env, driver)
    print(table)
    assert all(c.passed for c in checks.values()), table
    assert {mode for _name, mode in checks} == {'lockstep', 'realtime'}
    assert len(checks) == 18
    assert 'bit for bit' in checks[('reference jack model', 'lockstep')].detail
    assert (tmp_path / 'conformance.json').is_file()


def test_conformance_check_fails_a_restarting_watchdog_and_a_non_latching_e_stop(ros_env,
                                                                               tmp_path):
    checks, table = _conformance(tmp_path, ros_env, [sys.executable, str(BROKEN)],
                                 modes=('realtime',))
    print(table)
    assert not checks[('watchdog', 'realtime')].passed, table
    assert 'never fires' in checks[('watchdog', 'realtime')].detail
    assert not checks[('e-stop (latching)', 'realtime')].passed, table
    assert checks[('answers every step', 'realtime')].passed, table  # the rest is right
    assert checks[('limits', 'realtime')].passed, table


def test_a_reset_and_an_enable_queued_together_are_taken_in_that_order(ros_processes):
    """The actuator takes a queued reset before a queued enable (the order ``tankcar estop`` sends).

    Seen in a fresh-clone CI run beside a second job: the reset and the enable of
    ``tankcar estop --reset --enable`` both waited at the busy actuator, the executor took
    the enable first (creation order), refused it as latched and left the jacks off.
    """
    proc = ros_processes.python(SCRIPTS / 'estop_order.py')
    assert proc.wait(timeout=120) == 0, proc.describe()
    assert 'acked True True' in proc.stdout(), proc.describe()     # both were queued before the spin
    assert 'enabled True latched False' in proc.stdout(), proc.describe()


def test_estop_command_latches_and_resets_a_running_actuator(ros_env, ros_processes, tmp_path):
    from tankcar_sim.graph import rosenv
    actuator = ros_processes.start(rosenv.executable('tankcar_sim', 'actuator', ros_env)
                                   + ['--ros-args', '-p', 'wait_subscribers:=0',
                                      '-p', 'startup_timeout:=0.1'], name='actuator')
    actuator.wait_for_line('actuator ready', timeout=60)
    tankcar = rosenv.executable('tankcar_sim', 'tankcar', ros_env)

    def estop(*args: str) -> str:
        proc = ros_processes.start(tankcar + ['estop', '--timeout', '30', *args], name='estop')
        assert proc.wait(timeout=90) == 0, proc.describe()
        return proc.stdout()
    assert 'estop: sent on /tankcar/enable to 1 subscriber' in estop()
    actuator.wait_for_line('DISABLED', timeout=30)
    estop('--enable')  # latched: refused
    actuator.wait_for_line('enable while latched', timeout=30)
    out = estop('--reset', '--enable')
    assert 'reset: sent on /tankcar/estop_reset' in out and 'enable: sent' in out
    actuator.wait_for_line('e-stop reset on /tankcar/estop_reset', timeout=30)
    actuator.wait_for_line('enabled on /tankcar/enable', timeout=30)
