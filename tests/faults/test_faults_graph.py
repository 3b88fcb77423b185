"""Faults on the real multi-process graph (issue 10): a node killed or stopped mid-run.

Each test starts the nodes as separate processes (the params files of
``plan_graph``, the runner's environment), injects the fault and checks
detection, reaction and what the bag holds. The controller-killed case
(watchdog to passive and back, in the diagnostics and the bag) and a
silent node in lockstep are in tests/graph/test_graph_faults.py.
"""
from __future__ import annotations

import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosutil import probe_node

from tankcar_sim.bags import recovery
from tankcar_sim.bags import writer as bagcore
from tankcar_sim.bags import reader as bagread
from tankcar_sim.graph import rosenv
from tankcar_sim.graph.runner import GraphConfig, dds_environment, plan_graph

pytestmark = pytest.mark.ros

EXECUTABLES = {'plant': ('tankcar_sim', 'plant'), 'actuator': ('tankcar_sim', 'actuator'),
               'recorder': ('tankcar_sim', 'recorder'), 'track': ('tankcar_track', 'track'),
               'controller': ('tankcar_lqr', 'controller')}


def _start(plan, ros_processes, env, names=None):
    """Start the nodes as ``tankcar graph`` does, with its scheduling (SCHED_FIFO in realtime when allowed)."""
    from tankcar_sim.graph.runner import rt_priorities
    prios, _ = rt_priorities(plan.config)
    procs = {}
    for name in names or plan.nodes:
        pkg, exe = EXECUTABLES[name]
        prefix = ['chrt', '-f', str(prios[name])] if name in prios else []
        argv = prefix + rosenv.executable(pkg, exe, env) + ['--ros-args', '--params-file',
                                                            str(plan.params_files[name])]
        procs[name] = ros_processes.start(argv, name=name, env=env)
    return procs


def _graph(tmp_path, ros_env, ros_processes, **kwargs):
    config = GraphConfig(out=tmp_path / 'run', env=ros_env, **kwargs)
    plan = plan_graph(config)
    env = dds_environment(plan.out, rosenv.node_env(ros_env))
    return plan, _start(plan, ros_processes, env)


def _stop(procs, *names):
    for name in names:
        procs[name].signal(signal.SIGINT)
    return {name: procs[name].wait(timeout=20) for name in names}


def _plant_step(plant) -> int:
    """Newest step of the plant's progress lines (``progress t=... step K/N``), -1 before the first."""
    import re
    steps = re.findall(r'progress t=\S+ s step (\d+)/', plant.output())
    return int(steps[-1]) if steps else -1


def _wait_for_step(plant, step: int, guard: float = 120.0) -> None:
    """Wait until the plant's progress reaches ``step``; ``guard`` s is a hang guard only."""
    deadline = time.monotonic() + guard
    while _plant_step(plant) < step:
        assert plant.alive(), plant.describe()
        assert time.monotonic() < deadline, f'plant did not reach step {step}:\n{plant.describe()}'
        time.sleep(0.05)


def _wait_for_steps(plant, steps: int, timeout: float = 120.0) -> None:
    """Wait until the plant's progress lines show ``steps`` more steps than the next line to come."""
    pattern = re.compile(r'progress t=\S+ s step (\d+)/')

    def progress() -> list[int]:
        return [int(m.group(1)) for m in pattern.finditer(plant.output())]
    deadline = time.monotonic() + timeout
    seen = len(progress())
    while len(progress()) <= seen:  # the first line after now: at or past the event
        assert time.monotonic() < deadline and plant.alive(), plant.describe()
        time.sleep(0.05)
    start = progress()[seen]
    while progress()[-1] < start + steps:
        assert time.monotonic() < deadline and plant.alive(), plant.describe()
        time.sleep(0.05)


def _statuses(bag: Path, name: str) -> list:
    return [e for e in bagread.read_bag(bag).diagnostics if e.name == name]


# ----------------------------------------------------------------- actuator

def test_actuator_killed_in_lockstep_stops_the_plant_naming_the_actuator(
        ros_processes, ros_env, tmp_path):
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', duration=60.0,
                         timeout=1.5, record=False)
    procs['plant'].wait_for_line(r'progress t=', timeout=60)
    procs['actuator'].signal(signal.SIGKILL)
    assert procs['plant'].wait(timeout=30) == 1, procs['plant'].describe()
    err = procs['plant'].stderr()
    line = next(x for x in err.splitlines() if x.startswith('plant: error:'))
    assert 'lockstep stalled at step' in line and 'no answer within' in line
    assert '/tankcar/jack_force (actuator node; last answered step:' in line
    assert '/tankcar/track' not in line  # only the silent node is named
    stats = json.loads(plan.stats_path('plant').read_text())
    assert stats['error'] == line.removeprefix('plant: error: ') and not stats['finished']


def test_actuator_killed_in_realtime_the_plant_runs_with_passive_jacks(
        ros_processes, ros_env, tmp_path):
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', mode='realtime',
                         duration=3.0, plant_trajectory=True)
    plant = procs['plant']
    plant.wait_for_line(r'progress t=', timeout=60)  # ~1 s of control
    procs['actuator'].signal(signal.SIGKILL)
    assert plant.wait(timeout=60) == 0, plant.describe()  # the run goes on to its end
    assert _stop(procs, 'track', 'controller') == {'track': 0, 'controller': 0}
    assert _stop(procs, 'recorder') == {'recorder': 0}
    log = plant.output()
    assert 'no applied force on /tankcar/jack_force' in log and 'jacks treated as passive' in log
    stats = json.loads(plan.stats_path('plant').read_text())
    (event,) = [e for e in stats['input_events'] if e['event'] == 'jacks_passive']
    traj = np.load(plan.out / 'plant_trajectory.npz')
    force = np.max(np.abs(traj['u_applied']), axis=1)
    assert force[:event['step']].max() > 100.0          # active before
    assert np.all(force[event['step']:] == 0.0)          # zero force after the timeout
    assert np.all(np.isfinite(traj['x']))
    warn = [e for e in _statuses(plan.out / 'bag', 'tankcar/plant/inputs') if e.level_name == 'WARN']
    assert warn and 'jacks treated as passive' in warn[0].message
    assert warn[0].values['jacks_passive'] == 'True'


# ----------------------------------------------------------------- recorder

@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recorder_stopped_mid_run_leaves_a_complete_valid_bag(
        ros_processes, ros_env, tmp_path, signum):
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', duration=4.0,
                         plant_trajectory=True)
    procs['plant'].wait_for_line(r'progress t=', timeout=60)
    procs['recorder'].signal(signum)
    assert procs['recorder'].wait(timeout=20) == 0, procs['recorder'].describe()
    assert procs['plant'].wait(timeout=60) == 0, procs['plant'].describe()  # not disturbed
    assert _stop(procs, 'track', 'actuator', 'controller') == {
        'track': 0, 'actuator': 0, 'controller': 0}
    bag = plan.out / 'bag'
    assert (bag / 'metadata.yaml').is_file() and not (bag / bagcore.IN_PROGRESS_FILE).exists()
    assert recovery.recover_bag(bag).status == 'intact'
    run = bagread.read_bag(bag)
    assert not run.recovered and not any('never closed' in n for n in run.notes)
    n = plan.scenario.n_steps + 1
    k = np.round(run.t / plan.scenario.dt).astype(int)
    assert 0 < len(run) < n and np.array_equal(k, np.arange(len(run)))  # rows 0..K, no gap
    traj = np.load(plan.out / 'plant_trajectory.npz')
    assert np.array_equal(run.x, traj['x'][:len(run)])  # the run up to the stop, exactly
    last = len(run) - 1
    # the answers to the recorded states are there too (bar the last few in flight)
    assert run.exact[bagread.FORCE_TOPIC] >= last - 10
    counts = json.loads(bagcore.read_metadata(bag)['custom_data']['message_counts'])
    assert counts['/tankcar/state'] == len(run)


def test_recorder_sigkilled_bag_is_recovered_within_the_bound_and_reported(
        ros_processes, ros_env, tmp_path):
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', duration=3.0,
                         plant_trajectory=True)
    plant, recorder = procs['plant'], procs['recorder']
    _wait_for_step(plant, 600)  # counted: lockstep runs at the machine's pace (~140 steps/s seen)
    # Pause the car: the graph goes quiet; everything received is flushed within
    # flush_period + 2 x reorder_window (0.45 s) -- the documented bound of what a SIGKILL can lose.
    plant.signal(signal.SIGSTOP)
    bag = plan.out / 'bag'
    seen, stable_since = None, time.monotonic()
    while time.monotonic() - stable_since < 3 * bagcore.DEFAULT_FLUSH_PERIOD + 0.2:
        counts = recovery.scan_bag(bag)
        if counts != seen:
            seen, stable_since = counts, time.monotonic()
        time.sleep(0.05)
    flushed = seen['/tankcar/state']
    assert flushed > 500
    recorder.signal(signal.SIGKILL)
    assert recorder.wait(timeout=10) == -signal.SIGKILL
    plant.signal(signal.SIGCONT)
    assert plant.wait(timeout=60) == 0, plant.describe()
    _stop(procs, 'track', 'actuator', 'controller')
    assert not (bag / 'metadata.yaml').exists() and (bag / bagcore.IN_PROGRESS_FILE).exists()

    # tankcar report reads the recovered part (on a repaired copy; the bag is not changed)
    from tankcar_sim.cli import main as tankcar
    assert tankcar(['report', str(bag), '--out', str(tmp_path / 'report'), '--no-figures']) == 0
    report = (tmp_path / 'report' / 'report.md').read_text()
    assert 'damaged or incomplete' in report and 'never closed' in report
    run = bagread.read_bag(bag)
    assert run.recovered and len(run) >= flushed  # nothing flushed was lost
    traj = np.load(plan.out / 'plant_trajectory.npz')
    assert np.array_equal(run.x, traj['x'][:len(run)])
    assert run.custom_data['controller'] == 'lqr'  # the run metadata survives (sidecar)
    assert json.loads(run.custom_data['scenario'])['duration_s'] == 3.0


# -------------------------------------------------------------------- plant

def test_plant_killed_the_other_nodes_notice_and_report(ros_processes, ros_env, tmp_path):
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', duration=60.0)
    procs['plant'].wait_for_line(r'progress t=', timeout=60)
    procs['plant'].signal(signal.SIGKILL)
    procs['actuator'].wait_for_line(r'no state on /tankcar/state for .* \(plant node', timeout=10)
    procs['controller'].wait_for_line(r'no state on /tankcar/state for .* \(plant node', timeout=10)
    procs['track'].wait_for_line(r'no message on /clock for .* \(plant node', timeout=10)
    time.sleep(0.3)
    assert _stop(procs, 'track', 'actuator', 'controller') == {
        'track': 0, 'actuator': 0, 'controller': 0}
    assert _stop(procs, 'recorder') == {'recorder': 0}
    warn = _statuses(plan.out / 'bag', 'tankcar/actuator/plant')
    assert warn and warn[0].level_name == 'WARN' and 'plant node' in warn[0].message
    actuator = json.loads(plan.stats_path('actuator').read_text())
    assert [e['event'] for e in actuator['input_events']] == ['state_silent']


def test_runner_exits_non_zero_naming_the_killed_plant(ros_processes, ros_env, tmp_path):
    out = tmp_path / 'g'
    tankcar = str(Path(sys.executable).with_name('tankcar'))
    graph = ros_processes.start([tankcar, 'graph', '--controller', 'passive', '--duration', '60',
                                 '--out', str(out), '--no-record'], name='graph')
    graph.wait_for_line(r't = \S+/60', timeout=90)  # progress: the plant is stepping
    plant = _child(graph.pid, 'tankcar_sim.nodes.plant')
    os.kill(plant, signal.SIGKILL)
    assert graph.wait(timeout=60) == 1, graph.describe()
    err = graph.stderr().strip().splitlines()[-1]
    assert err.startswith('tankcar: error:') and "node 'plant' failed (killed by signal 9)" in err
    summary = json.loads((out / 'graph.json').read_text())
    assert summary['exit_codes']['plant'] == -signal.SIGKILL
    assert all(code is not None for code in summary['exit_codes'].values())  # all stopped


def _child(parent: int, marker: str) -> int:
    """Pid of the child of ``parent`` whose command line contains ``marker`` (ours only)."""
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/stat') as f:
                ppid = int(f.read().rsplit(')', 1)[1].split()[1])
            with open(f'/proc/{pid}/cmdline', 'rb') as f:
                cmdline = f.read().decode(errors='replace')
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and marker in cmdline:
            return int(pid)
    raise AssertionError(f'no child of {parent} runs {marker}')


# ------------------------------------------------------------------ e-stop

def test_enable_topic_e_stop_latches_ramps_to_zero_and_re_enables_after_reset(
        ros_processes, ros_env, tmp_path):
    from std_msgs.msg import Bool, Empty
    plan, procs = _graph(tmp_path, ros_env, ros_processes, controller='lqr', duration=6.0,
                         plant_trajectory=True)
    plant = procs['plant']
    with probe_node('estop_probe') as (node, _executor):
        pub = node.create_publisher(Bool, '/tankcar/enable', 10)
        reset = node.create_publisher(Empty, '/tankcar/estop_reset', 10)
        deadline = time.monotonic() + 20
        while (min(pub.get_subscription_count(), reset.get_subscription_count()) < 2
               and time.monotonic() < deadline):
            time.sleep(0.05)
        # the actuator and the recorder (enable and reset messages are in the bag)
        assert pub.get_subscription_count() == 2 and reset.get_subscription_count() == 2
        _wait_for_step(plant, 900)  # ~0.9 s of control, counted: lockstep runs at the machine's pace
        pub.publish(Bool(data=False))
        procs['actuator'].wait_for_line('DISABLED', timeout=60)
        _wait_for_steps(plant, 350)  # steps, not seconds: the lockstep rate depends on load
        pub.publish(Bool(data=True))  # latched: refused
        procs['actuator'].wait_for_line('enable while latched', timeout=60)
        reset.publish(Empty())
        procs['actuator'].wait_for_line('e-stop reset on /tankcar/estop_reset', timeout=60)
        pub.publish(Bool(data=True))
        procs['actuator'].wait_for_line('enabled on /tankcar/enable', timeout=10)
        assert plant.wait(timeout=60) == 0, plant.describe()
    _stop(procs, 'track', 'actuator', 'controller')
    _stop(procs, 'recorder')
    actuator = json.loads(plan.stats_path('actuator').read_text())
    events = [e['event'] for e in actuator['watchdog_events']]
    assert events == ['disabled', 'reset', 'enabled'] and actuator['enabled'] is True
    assert actuator['core']['refused_enables'] == 1
    from tankcar_sim.graph.runner import bag_counts
    counts = bag_counts(plan.out / 'bag')
    assert counts['/tankcar/enable'] == 3 and counts['/tankcar/estop_reset'] == 1
    assert actuator['core']['disabled_answers'] > 300
    (off,) = [e['step'] for e in actuator['watchdog_events'] if e['event'] == 'disabled']
    (on,) = [e['step'] for e in actuator['watchdog_events'] if e['event'] == 'enabled']
    traj = np.load(plan.out / 'plant_trajectory.npz')
    force = np.max(np.abs(traj['u_applied']), axis=1)
    assert force[off - 50:off].min() > 100.0                 # active before the e-stop
    ramp = force[off + 1:on]
    assert np.all(np.diff(ramp) <= 1e-9)                       # ramp down, never a jump up
    assert ramp[0] > 0.5 * force[off] and ramp[-1] < 1.0       # through the jack lag to zero
    assert on + 200 < len(force) and force[on + 200:].max() > 100.0  # active again
    warn = [e for e in _statuses(plan.out / 'bag', 'tankcar/actuator/watchdog')
            if 'DISABLED' in e.message]
    assert warn and warn[0].level_name == 'WARN' and warn[0].values['enabled'] == 'False'
