"""The ROS-free logic of the graph nodes: controller, actuator watchdog, plant stepper, track table."""
from __future__ import annotations

import numpy as np
import pytest

from tankcar_lqr.gains import Gains, control_law
from tankcar_lqr.errors import LqrError
from tankcar_lqr.node import ControllerCore
from tankcar_track.node import TrackTable, build_excitation
from tankcar_track.errors import TrackError

from tankcar_sim.vehicle import layout
from tankcar_sim.simulation.actuator import JackActuator, JackParams, load_jack_params
from tankcar_sim.cores.actuator import ActuatorCore
from tankcar_sim.cores.common import JointStateCodec, NodeError, encode_clock
from tankcar_sim.cores.plant import (_W_ORDER, HOUSEKEEPING_HOLD, LoopStats, PlantStepper,
                                     housekeeping_due)


def _gains(seed: int = 0) -> Gains:
    rng = np.random.default_rng(seed)
    n, m = layout.N_STATES, layout.N_JACKS
    return Gains(K=rng.standard_normal((m, n)) * 1e4, state_names=layout.STATE_NAMES,
                 input_names=layout.JACK_NAMES, dt=1e-3, Q=np.eye(n), R=np.eye(m),
                 closed_loop_eigenvalues=np.full(n, 0.5), provenance={'test': True})


def _state(x: np.ndarray, stamp: int, names=layout.DOF_NAMES) -> bytes:
    codec = JointStateCodec(names, ('position', 'velocity'))
    return codec.encode(stamp, position=x[:len(names)], velocity=x[len(names):])


# ------------------------------------------------------------- controller

def test_controller_answers_with_the_shared_control_law():
    gains = _gains()
    core = ControllerCore(gains)
    x = np.random.default_rng(1).standard_normal(layout.N_STATES) * 1e-3
    command, reason = core.answer(_state(x, 7_000_000))
    assert reason is None
    stamp, arrays = JointStateCodec(layout.JACK_NAMES, ('effort',)).decode(command)
    assert stamp == 7_000_000  # the stamp of the state it answers
    assert np.array_equal(arrays['effort'], control_law(gains.K, x))  # bit for bit


def test_controller_refuses_wrong_names_once_per_kind_with_the_names():
    core = ControllerCore(_gains())
    wrong = layout.DOF_NAMES[:-1] + ('slosh_angle',)
    x = np.zeros(layout.N_STATES)
    for k in range(3):
        command, reason = core.answer(_state(x, k * 1_000_000, wrong))
        assert command is None
    assert 'pendulum_roll' in reason and 'slosh_angle' in reason
    assert core.refused == {'wrong joint names': 3}
    x[3] = np.nan
    command, reason = core.answer(_state(x, 0))
    assert command is None and reason.startswith('non-finite state')
    assert core.refused['non-finite state'] == 1


def test_controller_passive_publishes_zeros_and_checks_gains_layout():
    core = ControllerCore(_gains(), controller='passive')
    command, _ = core.answer(_state(np.ones(layout.N_STATES), 0))
    assert np.array_equal(JointStateCodec(layout.JACK_NAMES, ('effort',)).decode(command)[1]['effort'],
                          np.zeros(4))
    core = ControllerCore(None, 'passive', joint_names=layout.DOF_NAMES, input_names=layout.JACK_NAMES)
    assert core.answer(_state(np.ones(layout.N_STATES), 0))[1] is None
    with pytest.raises(LqrError, match='needs a gains_file'):
        ControllerCore(None, 'lqr')
    g = _gains()
    bad = Gains(K=g.K, state_names=tuple(reversed(g.state_names)), input_names=g.input_names,
                dt=g.dt, Q=g.Q, R=g.R, closed_loop_eigenvalues=g.closed_loop_eigenvalues)
    with pytest.raises(LqrError, match=r'not \[q; q_rate\] pairs'):
        ControllerCore(bad)


# --------------------------------------------------------------- actuator

def _jack() -> JackActuator:
    return JackActuator(load_jack_params(), 1e-3, n=layout.N_JACKS)


def test_actuator_answers_each_state_with_its_command_through_the_jack_model():
    core = ActuatorCore(_jack(), timeout=0.05)
    reference = _jack()
    for k in range(5):
        assert core.on_state(k, now=float(k)) == []
        u = np.full(4, 1000.0 * (k + 1))
        (answered, force), = core.on_command(k, u, now=k + 0.001)
        assert answered == k and np.array_equal(force, reference.step(u))
    assert core.on_command(3, np.ones(4), now=9.0) == []  # stale: already answered
    assert core.counts['stale_commands'] == 1 and not core.engaged


def test_watchdog_ramps_to_zero_and_releases_on_the_next_command():
    jack = _jack()
    core = ActuatorCore(jack, timeout=0.05)
    for k in range(50):  # build up a force
        core.on_state(k, now=k * 1e-3)
        core.on_command(k, np.full(4, 20e3), now=k * 1e-3)
    loaded = jack.force.copy()
    assert np.all(loaded > 1e4)
    core.on_state(50, now=0.050)
    assert core.poll(now=0.099) == [] and not core.engaged
    (k, force), = core.poll(now=0.101)  # no command for state 50 within 0.05 s
    assert k == 50 and core.engaged and core.events[-1]['event'] == 'engaged'
    forces = [force]
    for k in range(51, 200):  # engaged: every state answered at once with a zero command
        (answered, force), = core.on_state(k, now=0.1 + k * 1e-3)
        assert answered == k
        forces.append(force)
    forces = np.array(forces)
    assert np.all(np.diff(forces, axis=0) <= 0)  # monotone ramp down
    assert np.all(forces[-1] < 1.0)              # passive: ~zero after 15 tau
    # while engaged a state is answered at once; its (late) command only releases
    assert len(core.on_state(200, now=1.0)) == 1
    assert core.on_command(200, np.full(4, 5e3), now=1.001) == []
    assert not core.engaged and core.events[-1]['event'] == 'released'
    assert core.on_state(201, now=1.002) == []  # control again: waits for its command
    (k, force), = core.on_command(201, np.full(4, 5e3), now=1.0021)
    assert k == 201 and np.all(force > forces[-1])


def test_a_backlog_of_old_commands_does_not_release_the_watchdog():
    """A restarted controller answering states older than the newest answered one is not live yet."""
    core = ActuatorCore(_jack(), timeout=0.05)
    core.on_state(0, now=0.0)
    core.poll(now=0.06)
    assert core.engaged
    for k in range(1, 300):  # engaged: answered at once
        assert len(core.on_state(k, now=0.06 + k * 1e-3)) == 1
    stale = core.counts['stale_commands']
    # DDS hands the new controller states it still held: all arrived (0.16..0.349 s)
    # more than the timeout before their commands (0.4 s)
    for k in range(100, 290):
        assert core.on_command(k, np.full(4, 5e3), now=0.4) == []
    assert core.engaged and core.events[-1]['event'] == 'engaged'
    assert core.counts['stale_commands'] == stale + 190
    assert core.on_command(299, np.full(4, 5e3), now=0.41) == []  # caught up: released
    assert not core.engaged and core.events[-1] == {'event': 'released', 'step': 299, 'wall': 0.41}


def test_a_live_command_overtaken_by_zero_answers_releases_the_watchdog():
    """Engaged, the plant's next states are answered at once; a live controller's command lags them."""
    core = ActuatorCore(_jack(), timeout=0.05)
    core.on_state(0, now=0.0)
    core.poll(now=0.06)
    for k in range(1, 20):
        assert len(core.on_state(k, now=0.06 + k * 1e-3)) == 1
    # the command for state 16 (arrived 0.076 s) comes at 0.08 s, after states 17..19
    # were answered with zero: within the timeout of its state, so live
    assert core.on_command(16, np.full(4, 5e3), now=0.08) == []
    assert not core.engaged and core.events[-1] == {'event': 'released', 'step': 16, 'wall': 0.08}
    assert core.on_state(20, now=0.081) == []  # control again: waits for its command
    (k, force), = core.on_command(20, np.full(4, 5e3), now=0.0811)
    assert k == 20 and np.all(force > 0)
    # at the timeout's edge: a command 0.05 s after its state still releases, later not
    core = ActuatorCore(_jack(), timeout=0.05)
    core.on_state(0, now=0.0)
    core.poll(now=0.06)
    for k, t in ((1, 0.1), (2, 0.101), (3, 0.102)):
        core.on_state(k, now=t)
    assert core.on_command(1, np.ones(4), now=0.1505) == [] and core.engaged  # 50.5 ms: stale
    assert core.on_command(2, np.ones(4), now=0.1509) == [] and not core.engaged  # 49.9 ms: live


def test_command_that_overtook_its_state_during_the_e_stop_is_applied_on_enable():
    jack, reference = _jack(), _jack()
    core = ActuatorCore(jack, timeout=0.05)
    codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
    core.on_state(0, now=0.0)
    assert len(core.on_command(0, np.full(4, 100.0), now=0.0)) == 1
    reference.step(np.full(4, 100.0))
    assert core.set_enabled(False, now=0.001) == []
    # command 1 arrives before state 1, while disabled: refused, not applied
    assert core.command_message(codec.encode(1_000_000, effort=np.full(4, 7.0)), now=0.002) == []
    assert core.refusals.counts['disabled'] == 1
    assert core.set_enabled(True, now=0.0025) == [] and not core.enabled  # latched
    assert core.reset(now=0.0026) and not core.enabled  # a reset enables nothing by itself
    (k, force), = core.set_enabled(True, now=0.003)  # enabled: step 1 gets its command
    assert k == 1 and np.array_equal(force, reference.step(np.full(4, 7.0)))
    assert core.on_state(1, now=0.004) == [] and not core.pending  # answered already
    assert core.poll(now=1.0) == [] and not core.engaged  # no watchdog for step 1
    # a command held for a step that was answered meanwhile (zero) is dropped
    core.set_enabled(False, now=1.1)
    core.command_message(codec.encode(3_000_000, effort=np.full(4, 9.0)), now=1.1)
    core.on_state(2, now=1.2)  # disabled: answered with zero at once ...
    core.on_state(3, now=1.2)  # ... through step 3
    core.reset(now=1.25)
    assert core.last_answered == 3 and core.set_enabled(True, now=1.3) == []


def test_actuator_newer_command_supersedes_older_states_without_a_burst():
    jack, reference = _jack(), _jack()
    core = ActuatorCore(jack, timeout=1.0)
    core.on_state(0, now=0.0)
    core.on_state(1, now=0.001)
    (k, force), = core.on_command(1, np.ones(4), now=0.002)
    assert k == 1 and np.array_equal(force, reference.step(np.ones(4)))  # one jack step
    assert core.counts['superseded_states'] == 1
    assert core.on_command(0, np.ones(4), now=0.003) == []
    for k in (2, 3, 4):
        core.on_state(k, now=0.004)
    (k, force), = core.poll(now=1.1)  # watchdog: one zero step for the newest state
    assert k == 4 and np.array_equal(force, reference.step(np.zeros(4)))


# ------------------------------------------------------------------ plant

def test_w_gather_equals_layout_disturbance_vector():
    rng = np.random.default_rng(2)
    values, rates = rng.standard_normal((2, 4, 6))
    flat = np.concatenate([values.ravel(), rates.ravel()])
    assert np.array_equal(flat[_W_ORDER], layout.disturbance_vector(values, rates))


def test_lockstep_stepper_reproduces_the_offline_loop_bit_for_bit():
    from tankcar_sim.control.design import design_gains
    from tankcar_sim.vehicle.model import build_model
    from tankcar_sim.simulation.scenario import paper_scenario
    from tankcar_sim.simulation.simulate import excitation_w, initial_state, run_scenario, vehicle_plant
    scenario = paper_scenario(duration=0.3)
    model = build_model(scenario.params, scenario.speed)
    plant = vehicle_plant(model, scenario.dt)      # the nonlinear contact (default), as the node
    assert not plant.is_linear
    gains = design_gains(scenario.params, scenario.speed, scenario.dt, **dict(scenario.design_options))
    excitation = scenario.track()
    values, rates = excitation.sample(scenario.n_steps + 1, scenario.dt)
    x0 = initial_state(model, plant, excitation_w(scenario.track(), 1, scenario.dt)[0])   # as the node
    stepper = PlantStepper(plant, scenario.n_steps, x0=x0, record=True)
    jack = JackActuator(load_jack_params(), scenario.dt, n=layout.N_JACKS)
    while not stepper.finished:
        k = stepper.k
        assert stepper.offer_track(k, values[k].ravel(), rates[k].ravel())
        assert not stepper.ready
        assert stepper.offer_force(k, jack.step(control_law(gains.K, stepper.x)))
        stepper.advance()
    reference = run_scenario(scenario, 'lqr', K=gains.K, model=model, plant=plant,
                             excitation=excitation, outputs=False)
    assert np.array_equal(stepper.xs, reference.x)
    assert np.array_equal(stepper.us, reference.u_applied)
    assert np.array_equal(stepper.ws, reference.w)


def test_lockstep_stepper_refuses_future_stale_and_non_finite_answers():
    stepper = PlantStepper(_FakePlant(), 3, dt=1e-3)
    assert stepper.offer_force(0, np.zeros(4)) and stepper.offer_track(0, np.zeros(24), np.zeros(24))
    stepper.advance()
    assert stepper.k == 1
    assert not stepper.offer_force(0, np.zeros(4)) and stepper.stale == 1
    assert not stepper.offer_track(5, np.zeros(24), np.zeros(24))  # never published: refused
    assert not stepper.offer_force(1, np.array([0.0, np.inf, 0.0, 0.0]))
    x_before = stepper.x.copy()
    with pytest.raises(NodeError, match='inputs of step 1 missing'):
        stepper.advance()
    assert np.array_equal(stepper.x, x_before)
    assert stepper.refusals.counts == {'stale stamp': 1, 'future stamp': 1,
                                       'non-finite jack force': 1}
    log = stepper.refusals.take_log()
    assert any('step 5 arrived while the plant is at step 1' in line for line in log)
    assert any('inf' in line for line in log) and stepper.refusals.take_log() == []


def test_realtime_stepper_holds_the_latest_inputs():
    stepper = PlantStepper(_FakePlant(), 5, hold=True)
    stepper.advance()  # no input yet: zeros
    assert stepper.offer_force(0, np.full(4, 2.0))
    stepper.advance()
    stepper.advance()  # force 0 held
    assert stepper.k == 3 and np.array_equal(stepper.force, np.full(4, 2.0))
    assert stepper.offer_force(2, np.full(4, 3.0)) and not stepper.offer_force(1, np.ones(4))
    assert stepper.stale == 1


class _FakePlant:
    """x_{k+1} = x_k + Bd u + Gd w with unit-ish matrices (for the stepper's bookkeeping)."""

    def __init__(self) -> None:
        self.Ad = np.eye(layout.N_STATES)
        self.Bd = np.ones((layout.N_STATES, layout.N_JACKS))
        self.Gd = np.ones((layout.N_STATES, layout.N_DISTURBANCES))


def test_realtime_housekeeping_waits_for_the_answer_in_flight_but_not_for_ever():
    # nothing in flight: the earlier of progress and diagnostics
    assert housekeeping_due(5.0, 3.0, in_flight=False) == 3.0
    # a state in flight: held, at most HOUSEKEEPING_HOLD (no answers at all: it still goes out)
    assert housekeeping_due(5.0, 3.0, in_flight=True) == 3.0 + HOUSEKEEPING_HOLD
    assert 0 < HOUSEKEEPING_HOLD <= 0.1


def test_trajectory_file_carries_the_wall_times_row_for_row(tmp_path):
    stepper = PlantStepper(_FakePlant(), 3, hold=True, record=True)
    stepper.advance()
    published = np.array([1.0, 1.001, 1.002, np.nan])
    answered = np.array([1.0003, np.nan, 1.0024, np.nan])
    path = stepper.save(tmp_path / 't.npz', 1e-3, wall_published=published,
                        wall_answered=answered)
    with np.load(path) as z:
        assert z['t'].shape == (2,) and z['x'].shape == (2, layout.N_STATES)
        assert np.array_equal(z['wall_published'], published[:2])
        assert np.array_equal(z['wall_answered'], answered[:2], equal_nan=True)


def test_loop_stats_of_a_window_are_those_of_its_states():
    stats = LoopStats(n_steps=5, dt=1e-3)
    publish = [0.0, 0.001, 0.002, 0.003, 0.004, 0.005]
    answer = [0.0002, 0.0012, 0.0031, 0.0033, None, 0.0052]  # step 2 answered after 3 was due
    for k, (p, a) in enumerate(zip(publish, answer)):
        stats.on_publish(k, p)
        if a is not None:
            stats.on_answer(k, a)
    whole = stats.summary()
    first, second = stats.summary(0, 3), stats.summary(3, 6)
    # lateness of the window's last state uses the next state's publish time
    assert (first['answers_late'], second['answers_late'], whole['answers_late']) == (1, 0, 1)
    assert (first['answers_lost'], second['answers_lost'], whole['answers_lost']) == (0, 1, 1)
    assert first['states_published'] + second['states_published'] == whole['states_published']
    assert first['latency_s']['max'] == pytest.approx(0.0011)
    assert second['latency_s']['max'] == pytest.approx(0.0003)
    assert stats.summary(4, 4)['states_published'] == 0 and stats.summary(9, 12)['latency_s']['p99'] is None


def test_loop_stats_from_known_times():
    stats = LoopStats(n_steps=4, dt=1e-3)
    publish = [0.0, 0.001, 0.002, 0.0035, 0.0045]
    answer = [0.0002, 0.0012, 0.0025, None, 0.0047]  # step 2 late? no: 0.0025 < 0.0035
    for k, (p, a) in enumerate(zip(publish, answer)):
        stats.on_publish(k, p, began=p - 1e-4 * (k + 1))
        if a is not None:
            stats.on_answer(k, a)
    stats.on_answer(1, 0.9)  # a duplicate answer does not move the first arrival
    s = stats.summary()
    assert s['states_published'] == 5 and s['answers_lost'] == 1 and s['answers_late'] == 0
    assert s['achieved_rate_hz'] == pytest.approx(4 / 0.0045)
    assert s['latency_s']['max'] == pytest.approx(0.0005)
    assert s['period_s']['max'] == pytest.approx(0.0015)
    assert s['state_publish_s']['max'] == pytest.approx(5e-4)  # inside publish(), not in latency
    stats.on_answer(3, 0.0050)  # after state 4 was published: late
    assert stats.summary()['answers_late'] == 1


# ------------------------------------------------------------------ track

def test_track_table_is_the_offline_sample():
    excitation = build_excitation('paper', 40 / 3.6, (0.0, 1.8, 8.4, 10.2), seed=3, realization=1,
                                  overrides='{"transition_start_time": 5.0}')
    table = TrackTable(excitation, 1e-3, 201)
    values, rates = excitation.sample(201, 1e-3)
    assert np.array_equal(table.values, values.reshape(201, -1))
    k = table.step_of(150_000_000)
    assert k == 150 and np.array_equal(table.at(k)[1], rates[150].ravel())
    far_values, _ = table.at(400)
    assert table.beyond == 1
    assert np.allclose(far_values, excitation.evaluate(np.array([0.4]))[0].ravel())
    with pytest.raises(TrackError, match='not on the step grid'):
        table.step_of(150_000_001)


def test_track_table_refuses_a_non_finite_row_and_is_read_only():
    class _Excitation:  # a track model that returns NaN at one sample
        def sample(self, n, dt):
            values, rates = np.zeros((n, 2, 6)), np.ones((n, 2, 6))
            values[3, 1, 4] = np.nan
            return values, rates

    table = TrackTable(_Excitation(), 1e-3, 5)
    stamp, values, rates = table.answer(encode_clock(2_000_000))
    assert stamp == 2_000_000 and np.all(rates[0] == 1.0)
    with pytest.raises(TrackError, match=r'non-finite excitation: step 3'):
        table.answer(encode_clock(3_000_000))
    with pytest.raises(ValueError, match='read-only'):
        table.values[4, 0] = np.nan  # the precomputed finiteness flags cannot go stale


def test_track_excitation_parameters_are_checked():
    with pytest.raises(TrackError, match='unknown track preset'):
        build_excitation('lab', 11.0, (0.0,), 0, 0)
    with pytest.raises(TrackError, match='not a JSON object'):
        build_excitation('paper', 11.0, (0.0,), 0, 0, overrides='{oops')
    with pytest.raises(TrackError, match="class must be 'paper' or 1..6"):
        build_excitation('paper', 11.0, (0.0,), 0, 0, track_class='worst')
    smooth = build_excitation('paper', 11.0, (0.0, 1.8), 0, 0, overrides='{"irregularities": false}')
    values, _ = smooth.sample(10, 1e-3)
    assert np.all(values[:, :, 2:] == 0.0)  # no irregularity channels on a perfect track


def test_jack_params_class_is_what_the_actuator_node_uses():
    # the node builds the same model object as the offline simulation
    params = load_jack_params()
    assert isinstance(params, JackParams)
    assert ActuatorCore(JackActuator(params, 1e-3), 0.05).jack.params == params


# ------------------------------------------------------------------- plan

def test_plan_writes_exact_parameters_and_guards_previous_runs(tmp_path):
    import json

    import yaml

    from tankcar_sim.graph.runner import GraphConfig, GraphError, plan_graph
    (tmp_path / 'bag').mkdir()
    with pytest.raises(GraphError, match='exists already.*--overwrite'):
        plan_graph(GraphConfig(out=tmp_path, controller='passive', duration=0.1))
    plan = plan_graph(GraphConfig(out=tmp_path, controller='passive', duration=0.1,
                                  overrides=('I_cz=4e5',), overwrite=True))
    assert not (tmp_path / 'bag').exists() and plan.gains_path is None

    def params(node: str) -> dict:
        return yaml.safe_load(plan.params_files[node].read_text())[node]['ros__parameters']
    plant, track = params('plant'), params('track')
    scenario = plan.scenario
    assert plant['speed'] == scenario.speed and track['speed'] == scenario.speed  # exact floats
    assert track['axle_offsets'] == list(scenario.params.axle_offsets)
    assert plant['set'] == ['I_cz=4e5'] and plant['params_digest'] == scenario.params.digest()
    assert scenario.params.I_cz == 4e5
    assert plant['recorder_node'] == 'recorder' and plant['actuator_node'] == 'actuator'  # by name
    assert json.loads(track['overrides'])['transition_start_time'] == scenario.transition_start_time
    assert params('controller')['joint_names'] == list(layout.DOF_NAMES)  # passive, no gains
    assert params('recorder')['output'] == str(tmp_path / 'bag')


def test_plan_passes_the_vehicle_preset_and_track_reading_to_the_plant(tmp_path):
    import json

    import yaml

    from tankcar_sim.cores.plant import scenario_from_parameters
    from tankcar_sim.graph.runner import GraphConfig, GraphError, plan_graph
    from tankcar_sim.vehicle.params import load_params, preset_path
    plan = plan_graph(GraphConfig(out=tmp_path, controller='passive', duration=0.1, vehicle='y25',
                                  track_input={'channels': 'vertical'}))
    plant = yaml.safe_load(plan.params_files['plant'].read_text())['plant']['ros__parameters']
    track = yaml.safe_load(plan.params_files['track'].read_text())['track']['ros__parameters']
    assert plant['vehicle'] == 'y25' and plant['params_file'] == ''
    y25 = load_params(preset_path('y25'))
    assert plant['params_digest'] == y25.digest() == plan.scenario.params.digest()
    # the plant node resolves the same vehicle and reading from its parameters
    node_scenario = scenario_from_parameters({'set': [], **plant})   # the node declares 'set'
    assert node_scenario.params.digest() == y25.digest()
    assert node_scenario.track_overrides == plan.scenario.track_overrides
    assert json.loads(track['overrides'])['channels'] == ['vertical_profile', 'cross_level']
    with pytest.raises(GraphError, match='not both'):
        GraphConfig(out=tmp_path, vehicle='y25', params_file=preset_path('paper'))
    with pytest.raises(GraphError, match='vehicle must be one of'):
        GraphConfig(out=tmp_path, vehicle='y26')


def test_external_nodes_plan_join_info_and_estop_path(tmp_path):
    from pathlib import Path

    import yaml
    from tankcar_sim.graph.runner import (GraphConfig, GraphError, GraphPlan, estop_info,
                                          join_info, parse_external, plan_graph)
    assert parse_external(['actuator', 'controller=my_ctrl']) == {'actuator': 'actuator',
                                                                 'controller': 'my_ctrl'}
    for bad, match in ((['plant'], 'must be one of'), (['actuator', 'actuator=x'], 'twice')):
        with pytest.raises(GraphError, match=match):
            parse_external(bad)
    with pytest.raises(GraphError, match='not a ROS node name'):
        GraphConfig(out=tmp_path, external={'actuator': 'bad-name'})
    config = GraphConfig(out=tmp_path, controller='passive', duration=0.1,
                         external=('actuator=rig',), external_timeout=33.0)
    plan = plan_graph(config)
    data = yaml.safe_load(plan.params_files['actuator'].read_text())
    assert list(data) == ['/**']  # whatever the external node's name
    jack = data['/**']['ros__parameters']['jack_params_file']
    assert Path(jack).is_absolute() and Path(jack).is_file()  # it cannot find the packaged one
    plant = yaml.safe_load(plan.params_files['plant'].read_text())['plant']['ros__parameters']
    assert plant['actuator_node'] == 'rig' and plant['startup_timeout'] == 33.0
    info = join_info(plan, {'ROS_DOMAIN_ID': '7', 'HOME': '/x'}, {'actuator': 20, 'plant': 20})
    assert info.env == {'ROS_DOMAIN_ID': '7'} and info.prefix('actuator') == ['chrt', '-f', '20']
    text = info.text()
    assert 'ROS_DOMAIN_ID=7 chrt -f 20 YOUR_ACTUATOR_COMMAND --ros-args --params-file' in text
    assert '-r __node:=rig' in text and 'up to 33 s' in text
    fifo = GraphPlan(config, plan.scenario, None, {}, plan.parameters, plan.params_files,
                     plan.nodes, scheduling="SCHED_FIFO {'plant': 20, 'actuator': 20}")
    assert estop_info(fifo)['sender_rt_priority'] == 21
    assert estop_info(plan)['sender_rt_priority'] == 0  # normal scheduling: no need


def test_conformance_sorts_realtime_answers_into_superseded_lost_and_out_of_order():
    from tankcar_sim.graph.conformance import ConformanceConfig, ConformanceError, classify_realtime_answers
    # states 10..19: 12, 13 overtaken by the answer to 14; 18, 19 after the newest answer
    superseded, lost, backward = classify_realtime_answers([10, 11, 14, 15, 16, 17], 10, 19)
    assert (superseded, lost, backward) == (2, [18, 19], [])
    assert classify_realtime_answers([10, 12, 11, 13], 10, 13) == (0, [], [(12, 11)])
    assert classify_realtime_answers([], 0, 2) == (0, [0, 1, 2], [])
    with pytest.raises(ConformanceError, match=r'max_superseded must be a share in 0..1, got 1.5'):
        ConformanceConfig(driver=['x'], out='.', max_superseded=1.5)


def test_commands_ahead_of_stalled_states_are_answered_a_far_future_stamp_is_refused():
    """A command may overtake its state; under load the states lagged > 100 steps behind answered commands."""
    codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
    core = ActuatorCore(_jack(), timeout=2.0)
    core.on_state(0, now=0.0)
    for k in range(200):   # the states stall at 0; each command is answered on arrival
        answers = core.command_message(codec.encode(k * 1_000_000, effort=np.full(4, 1e3)), now=0.001 * k)
        assert [a for a, _ in answers] == [k], k
    assert core.refusals.total == 0 and core.newest_state == 0 and core.last_answered == 199
    # 101 past both the newest state and the last answer: refused, named
    assert core.command_message(codec.encode(300 * 1_000_000, effort=np.ones(4)), now=0.3) == []
    assert core.refusals.counts['future stamp'] == 1
    assert core.refusals.take_log()[-1].endswith('more than 100 steps past the newest state 0 and the last '
                                                 'answered step 199')
