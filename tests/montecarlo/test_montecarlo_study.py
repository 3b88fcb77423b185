"""Orchestration of Monte Carlo studies on local Dask clusters (toy engine)."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from mc_toy_engine import ToyEngine

from tankcar_sim.cli import montecarlo_cmd
from tankcar_sim.montecarlo.study import QUANTITIES, YQ_QUANTITY, StudyConfig, dask_client, run_study
from tankcar_sim.montecarlo.store import StoreError, StudyStore

CONFIG = StudyConfig(runs=23, seed=7, speeds_kmh=(40.0, 60.0), fills=(0.5,), batch_size=5)


@pytest.fixture(scope='module')
def client():
    with dask_client(workers=2) as c:
        yield c


def _files(path):
    return {name: (path / name).read_text() for name in ('summary.json', 'runs.csv')}


@pytest.fixture(scope='module')
def reference(tmp_path_factory, client):
    out = tmp_path_factory.mktemp('ref') / 'study'
    outcome = run_study(CONFIG, out, engine=ToyEngine(), client=client, progress=None, figures=False)
    assert outcome.complete and outcome.new_batches == 2 * 5
    return _files(out)


def test_same_results_for_any_worker_count_and_batch_size(tmp_path, reference):
    for workers, batch in ((1, 3), (2, 23)):
        cfg = StudyConfig(**{**CONFIG.__dict__, 'batch_size': batch})
        out = tmp_path / f'w{workers}-b{batch}'
        outcome = run_study(cfg, out, engine=ToyEngine(), workers=workers, progress=None,
                            figures=False)
        assert outcome.complete
        assert _files(out) == reference


def test_interrupted_study_resumes_to_the_same_summary(tmp_path, client, reference):
    out = tmp_path / 'study'
    first = run_study(CONFIG, out, engine=ToyEngine(), client=client, stop_after_batches=3,
                      progress=None, figures=False)
    assert first.interrupted and first.summary is None
    stored = sorted(p.name for p in (out / 'batches').rglob('batch-*.npz'))
    assert len(stored) == 3
    assert not (out / 'summary.json').exists()
    # Resume with another batch size: the stored realizations are kept, the rest is cut anew.
    cfg = StudyConfig(**{**CONFIG.__dict__, 'batch_size': 4})
    second = run_study(cfg, out, engine=ToyEngine(), client=client, resume=True, progress=None,
                       figures=False)
    assert second.resumed and second.complete
    assert _files(out) == reference
    log = [json.loads(line) for line in (out / 'run-log.jsonl').read_text().splitlines()]
    assert [entry['interrupted'] for entry in log] == [True, False]
    assert log[0]['new_runs'] + log[1]['new_runs'] == 2 * CONFIG.runs


def test_resume_refuses_a_different_study(tmp_path, client):
    out = tmp_path / 'study'
    run_study(CONFIG, out, engine=ToyEngine(), client=client, stop_after_batches=1, progress=None,
              figures=False)
    other = StudyConfig(**{**CONFIG.__dict__, 'seed': 8})
    with pytest.raises(StoreError, match=r'seed: stored 7, requested 8'):
        run_study(other, out, engine=ToyEngine(), client=client, resume=True, progress=None)
    with pytest.raises(StoreError, match='tag: stored "v1", requested "v2"'):
        run_study(CONFIG, out, engine=ToyEngine('v2'), client=client, resume=True, progress=None)
    with pytest.raises(StoreError, match='pass --resume'):
        run_study(CONFIG, out, engine=ToyEngine(), client=client, progress=None)


def test_batch_failing_once_is_retried(tmp_path, client, reference):
    out = tmp_path / 'study'
    outcome = run_study(CONFIG, out, engine=ToyEngine(), client=client, faults={(1, 10): 1},
                        progress=None, figures=False)
    assert outcome.complete and outcome.retried == 1 and outcome.failures == []
    assert _files(out) == reference


def _cli_args(out, *extra):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    montecarlo_cmd.register(sub)
    return parser.parse_args(['montecarlo', '--runs', '23', '--seed', '7', '--speeds', '40', '60',
                              '--batch-size', '5', '--retries', '1', '--quiet', '--no-figures',
                              '--out', str(out), *extra])


def test_batch_always_failing_is_reported_with_nonzero_exit(tmp_path, capsys, reference):
    out = tmp_path / 'study'
    code = montecarlo_cmd.run(_cli_args(out, '--workers', '2', '--inject-fault', '0:15'),
                              engine=ToyEngine())
    assert code == 1
    err = capsys.readouterr().err
    assert 'FAILED case 0 realizations 15-19 after 2 attempts' in err
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['complete'] is False
    assert summary['failures'] == [{'case': 0, 'first': 15, 'last': 19, 'attempts': 2,
                                    'error': summary['failures'][0]['error']}]
    assert 'InjectedFault' in summary['failures'][0]['error']
    assert summary['cases'][0]['n_runs'] == 18 and summary['cases'][0]['missing_runs'] == 5
    # The failed batch is not dropped: a resume runs exactly it and completes the study.
    code = montecarlo_cmd.run(_cli_args(out, '--workers', '1', '--resume'), engine=ToyEngine())
    assert code == 0
    assert _files(out) == reference


def test_statistics_match_a_direct_loop(tmp_path, client):
    out = tmp_path / 'study'
    engine = ToyEngine()
    outcome = run_study(CONFIG, out, engine=engine, client=client, progress=None, figures=False)
    for case in CONFIG.cases:
        setup = engine.prepare(CONFIG, case)
        rows = [engine.run_single(setup, k) for k in range(CONFIG.runs)]
        passive = np.array([r['passive'] for r in rows])
        active = np.array([r['lqr'] for r in rows])
        stats = outcome.summary['cases'][case.index]
        for j, q in enumerate(QUANTITIES):
            s = stats['quantities'][q]
            assert s['passive']['mean'] == pytest.approx(passive[:, j].mean(), rel=1e-12)
            assert s['lqr']['p95'] == pytest.approx(np.percentile(active[:, j], 95), rel=1e-12)
            assert s['passive']['p99'] == pytest.approx(np.percentile(passive[:, j], 99), rel=1e-12)
            assert s['lqr']['max'] == active[:, j].max()
            red = 100 * (passive[:, j] - active[:, j]) / passive[:, j]
            assert s['reduction_percent']['lqr']['p50'] == pytest.approx(np.median(red), rel=1e-12)
        j = QUANTITIES.index(YQ_QUANTITY)
        yq = stats['yq_exceedance']
        assert yq['passive']['count'] == int(np.sum(passive[:, j] > 0.8))
        assert 0 < yq['passive']['count'] < CONFIG.runs  # the toy Y/Q straddles the limit
        assert yq['lqr']['probability'] == pytest.approx(np.mean(active[:, j] > 0.8))
    table = np.genfromtxt(out / 'runs.csv', delimiter=',', names=True)
    assert table.shape == (2 * CONFIG.runs,)
    assert np.array_equal(table['realization'][:CONFIG.runs], np.arange(CONFIG.runs))
    assert StudyStore(out).read_identity()['seed'] == 7


def test_figures_are_written(tmp_path, client):
    cfg = StudyConfig(runs=12, batch_size=6)
    out = tmp_path / 'study'
    run_study(cfg, out, engine=ToyEngine(), client=client, progress=None, figures=True)
    figures = sorted(p.name for p in (out / 'figures').glob('*.png'))
    assert figures == ['convergence-case0.png', 'hist-case0.png', 'reduction-case0.png']
    assert all((out / 'figures' / f).read_bytes()[:4] == b'\x89PNG' for f in figures)


def test_local_cluster_listens_on_loopback_only(client):
    import psutil
    from mc_toy_engine import worker_environment
    info = client.scheduler_info()
    assert info['address'].startswith('tcp://127.0.0.1:')
    assert len(info['workers']) == 2
    assert all(addr.startswith('tcp://127.0.0.1:') for addr in info['workers'])
    import os
    # Scheduler and nannies run in this process; the workers in their own.
    pids = [os.getpid(), *client.run(os.getpid).values()]
    listening = [c.laddr for pid in pids for c in psutil.Process(pid).net_connections(kind='inet')
                 if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 5  # scheduler, its HTTP API, 2 nannies, 2 workers
    assert {addr.ip for addr in listening} == {'127.0.0.1'}
    assert 8787 not in {addr.port for addr in listening}
    env = client.submit(worker_environment, pure=False).result()
    assert env == {'MALLOC_TRIM_THRESHOLD_': str(1 << 30), 'MALLOC_MMAP_THRESHOLD_': str(32 << 20),
                   'OPENBLAS_NUM_THREADS': '1'}


def _housekeeping(dask_worker):
    """Return a worker's housekeeping: its config values and whether its profiler runs (a Dask task)."""
    import dask
    from tankcar_sim.montecarlo.study import CLUSTER_DASK_CONFIG
    return ({key: dask.config.get(key) for key in CLUSTER_DASK_CONFIG},
            'profile' in dask_worker.periodic_callbacks)


def test_local_cluster_runs_with_less_housekeeping(client):
    from tankcar_sim.montecarlo.study import cluster_config
    want = cluster_config()
    assert want, 'this machine\'s Dask config sets every housekeeping key itself'
    before = list(client.run(_housekeeping).values())
    assert len(before) == 2
    for values, profiling in before:
        assert {k: values[k] for k in want} == want
        assert profiling is (want.get('distributed.worker.profile.enabled', True) is not False)
    # a worker its nanny starts again (memory-limit restart, crash) keeps the settings
    client.restart()
    assert list(client.run(_housekeeping).values()) == before


def test_cluster_config_keeps_what_the_user_set(monkeypatch):
    import dask
    from tankcar_sim.montecarlo.study import CLUSTER_DASK_CONFIG, cluster_config
    monkeypatch.setattr(dask.config, 'collect', lambda *a, **k: {})   # no config files, no DASK_*
    defaults = dask.config.merge(*dask.config.defaults)
    with dask.config.set({key: dask.config.get(key, config=defaults) for key in CLUSTER_DASK_CONFIG}):
        assert cluster_config() == CLUSTER_DASK_CONFIG
        with dask.config.set({'distributed.admin.tick.interval': '50ms',
                              'distributed.worker.memory.monitor-interval': '250ms'}):
            kept = cluster_config()
    assert set(kept) == set(CLUSTER_DASK_CONFIG) - {'distributed.admin.tick.interval',
                                                    'distributed.worker.memory.monitor-interval'}
    # a value in a config file or DASK_* variable is the user's, even at Dask's default
    monkeypatch.setattr(dask.config, 'collect',
                        lambda *a, **k: {'distributed': {'worker': {'profile': {'enabled': True}}}})
    assert 'distributed.worker.profile.enabled' not in cluster_config()


def test_ctrl_c_keeps_stored_batches_and_resume_completes(tmp_path, client, reference):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path
    out = tmp_path / 'study'
    here = Path(__file__).parent
    argv = [sys.executable, str(here / 'mc_cli_toy.py'), '0.2', '--runs', '23', '--seed', '7',
            '--speeds', '40', '60', '--batch-size', '2', '--workers', '2', '--no-figures',
            '--out', str(out)]
    proc = subprocess.Popen(argv, cwd=here, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        while len(list(out.glob('batches/case-*/batch-*.npz'))) < 2:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert 'Traceback' not in err  # workers ignore SIGINT; the client shuts them down
    stored = len(list(out.glob('batches/case-*/batch-*.npz')))
    assert 2 <= stored < 24  # 12 batches per case
    assert not (out / 'summary.json').exists()
    outcome = run_study(CONFIG, out, engine=ToyEngine(), client=client, resume=True,
                        progress=None, figures=False)
    assert outcome.resumed and outcome.complete and outcome.new_batches > 0
    assert _files(out) == reference


def test_attaches_to_an_existing_scheduler(tmp_path, client, reference):
    address = client.scheduler_info()['address']
    out = tmp_path / 'study'
    outcome = run_study(CONFIG, out, engine=ToyEngine(), scheduler=address, progress=None,
                        figures=False)
    assert outcome.complete
    assert _files(out) == reference
    log = json.loads((out / 'run-log.jsonl').read_text())
    assert log['scheduler'] == address and log['workers'] == 2
