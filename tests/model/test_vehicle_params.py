"""Parameter loading, overrides, fill level and validation errors."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from tankcar_sim.vehicle import slosh
from tankcar_sim.vehicle.params import (
    PARAM_NAMES, ParamsError, VehicleParams, load_params, parse_overrides, read_param_table)


@pytest.fixture(scope='module')
def preset():
    return load_params()


def _write(tmp_path: Path, mutate) -> Path:
    table = read_param_table()
    doc = {'schema': 'tankcar_vehicle/1', 'parameters': {k: dict(v) for k, v in table.items()}}
    mutate(doc['parameters'])
    path = tmp_path / 'car.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def test_paper_values_kept(preset):
    assert isinstance(preset, VehicleParams)
    assert (preset.m_w, preset.m_t, preset.m_c) == (1300.0, 2200.0, 31000.0)
    assert (preset.l_p, preset.m_p) == (0.95, 18304.6)
    assert (preset.f11, preset.f12, preset.f22, preset.f33) == (2.212e6, 3120.0, 16.0, 2.563e6)
    assert preset.I_cz == 29800.0 and preset.C_pz == 526737.0
    assert preset.provenance['m_w'] == 'paper' and preset.provenance['m_c'] == 'assumption'
    assert preset.axle_offsets == pytest.approx((0.0, 1.8, 8.4, 10.2))


def test_every_entry_has_unit_and_provenance():
    table = read_param_table()
    assert set(table) == set(PARAM_NAMES)
    for key, entry in table.items():
        assert entry['unit'], key
        text = {'paper': 'source', 'assumption': 'reason', 'derived': 'formula'}[entry['provenance']]
        assert entry[text], key
    assert 'flag' in table['I_cz']  # the ~10x low yaw inertia is flagged


def test_derived_values_match_file(preset):
    table = read_param_table()
    for key in ('I_p', 'm_fixed', 'W_ext'):
        assert getattr(preset, key) == pytest.approx(table[key]['value'], rel=1e-9), key
    assert preset.I_p == pytest.approx(preset.m_p * preset.l_p ** 2)
    assert preset.W_ext == pytest.approx(preset.g * (preset.m_c + preset.m_p + 2 * preset.m_t) / 4)


def test_fill_at_preset_keeps_paper_numbers(preset):
    assert load_params(fill=0.5) == preset
    assert load_params(fill=0.5).digest() == preset.digest()


def test_other_fill_recomputes_pendulum(preset):
    low = load_params(fill=0.3)
    pend = slosh.pendulum_from_fill(0.3, preset.tank_radius, preset.tank_length, preset.liquid_density)
    assert low.l_p == pytest.approx(pend.pendulum_length) and low.m_p == pytest.approx(pend.pendulum_mass)
    assert low.provenance['l_p'] == 'fill'
    # The empty body mass m_c - m_fixed stays the same.
    assert low.m_c - low.m_fixed == pytest.approx(preset.m_c - preset.m_fixed)
    assert low.m_p < preset.m_p and low.l_p > preset.l_p
    assert low.digest() != preset.digest()


def test_explicit_override_beats_fill():
    p = load_params(overrides={'l_p': '1.1'}, fill=0.3)
    assert p.l_p == 1.1 and p.provenance['l_p'] == 'override'


def test_fill_outside_table_rejected():
    with pytest.raises(ParamsError, match='fill'):
        load_params(fill=0.02)
    with pytest.raises(ParamsError, match="'fill'"):
        load_params(fill=1.5)


def test_overrides_parse_and_apply(preset):
    assert parse_overrides(['I_cz=4e5', 'm_c = 30000', 'I_cz=5e5']) == {'I_cz': '5e5', 'm_c': '30000'}
    p = load_params(overrides=parse_overrides(['I_cz=4e5']))
    assert p.I_cz == 4e5 and p.provenance['I_cz'] == 'override'
    assert p.digest() != preset.digest()
    with pytest.raises(ParamsError, match='KEY=VALUE'):
        parse_overrides(['I_cz'])


def test_unknown_override_suggests_nearest():
    with pytest.raises(ParamsError) as exc:
        load_params(overrides={'I_zc': 1.0})
    assert "'I_zc'" in str(exc.value) and 'I_cz' in str(exc.value)


def test_non_number_override_named():
    with pytest.raises(ParamsError) as exc:
        load_params(overrides={'m_w': 'heavy'})
    assert "'m_w'" in str(exc.value) and "'heavy'" in str(exc.value)


def test_negative_mass_override_named():
    with pytest.raises(ParamsError) as exc:
        load_params(overrides={'m_t': -2200})
    assert "'m_t'" in str(exc.value) and '-2200' in str(exc.value)


def test_file_unknown_key(tmp_path):
    path = _write(tmp_path, lambda t: t.__setitem__('K_pzz', dict(t['K_pz'])))
    with pytest.raises(ParamsError) as exc:
        load_params(path)
    assert "'K_pzz'" in str(exc.value) and 'K_pz' in str(exc.value)


def test_file_missing_key(tmp_path):
    path = _write(tmp_path, lambda t: t.pop('C_sz'))
    with pytest.raises(ParamsError, match='C_sz'):
        load_params(path)


def test_file_from_before_contact_substeps_takes_the_presets_entry_and_says_so(tmp_path):
    path = _write(tmp_path, lambda t: t.pop('contact_substeps'))
    p = load_params(path)
    assert p.contact_substeps == load_params().contact_substeps == 1.0
    table = read_param_table(path)
    assert 'written before the key existed' in table['contact_substeps']['reason']
    assert 'contact_substeps' not in yaml.safe_load(path.read_text())['parameters']   # file untouched


@pytest.mark.parametrize('bad', [0, 1.5, -2])
def test_contact_substeps_must_be_a_positive_integer(bad):
    with pytest.raises(ParamsError, match=rf"'contact_substeps' = {bad}.* must be an integer >= 1"):
        load_params(overrides={'contact_substeps': bad})


def test_file_non_number(tmp_path):
    path = _write(tmp_path, lambda t: t['K_py'].__setitem__('value', '1.4e6 N/m'))
    with pytest.raises(ParamsError) as exc:
        load_params(path)
    assert "'K_py'" in str(exc.value) and '1.4e6 N/m' in str(exc.value)


def test_file_negative_inertia(tmp_path):
    path = _write(tmp_path, lambda t: t['I_cx'].__setitem__('value', -37000.0))
    with pytest.raises(ParamsError) as exc:
        load_params(path)
    assert "'I_cx'" in str(exc.value) and '-37000' in str(exc.value)


def test_file_without_provenance(tmp_path):
    path = _write(tmp_path, lambda t: t['h_c'].pop('reason'))
    with pytest.raises(ParamsError, match="'h_c'.*reason"):
        load_params(path)


def test_missing_file_named(tmp_path):
    with pytest.raises(ParamsError, match='nope.yaml'):
        load_params(tmp_path / 'nope.yaml')


def test_half_fill_from_geometry_matches_paper(preset):
    pend = slosh.pendulum_from_fill(0.5, preset.tank_radius, preset.tank_length, preset.liquid_density)
    assert pend.depth_ratio == pytest.approx(0.5, abs=1e-12)
    assert pend.pendulum_length == pytest.approx(0.95, rel=0.02)
    assert pend.pendulum_mass == pytest.approx(18304.6, rel=0.02)
    assert pend.frequency == pytest.approx(0.51, abs=0.01)
    assert pend.fixed_mass + pend.pendulum_mass == pytest.approx(pend.liquid_mass)


@pytest.mark.parametrize('fill', [0.1, 0.25, 0.5, 0.75, 0.9])
def test_fill_depth_round_trip(fill):
    assert slosh.depth_ratio_to_fill(slosh.fill_to_depth_ratio(fill)) == pytest.approx(fill, abs=1e-12)


def test_slosh_table_points_and_monotony():
    # 25 % volume is h/D = 0.298 in the table; interpolation reproduces the node.
    assert slosh.fill_to_depth_ratio(0.25) == pytest.approx(0.298, abs=1e-3)
    lengths = [slosh.pendulum_from_fill(f, 1.0, 1.0, 1000.0).pendulum_length for f in (0.1, 0.3, 0.5, 0.7, 0.9)]
    assert all(a > b for a, b in zip(lengths, lengths[1:]))  # fuller tank: shorter pendulum
    with pytest.raises(slosh.SloshError, match='tank_radius'):
        slosh.pendulum_from_fill(0.5, -1.0, 1.0, 1000.0)
    with pytest.raises(slosh.SloshError, match='nan'):
        slosh.fill_to_depth_ratio(math.nan)
