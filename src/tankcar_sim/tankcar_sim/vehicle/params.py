"""Vehicle parameters of the tank car: YAML with unit and provenance -> frozen dataclass.

The packaged preset ``config/paper_tankcar.yaml`` holds every value of the
paper's parameter table (Feizi & Rezvani 2014) plus documented assumptions for
values the extracted table lacks or garbles. Each entry has ``value`` (SI),
``unit``, ``kind`` (validation class) and ``provenance`` (``paper`` with
``source``, ``assumption`` with ``reason``, ``derived`` with ``formula``).

Resolution order in :func:`load_params`:

1. the file's non-derived values;
2. ``overrides`` (``--set key=value``), then ``fill``;
3. fill level: at the file's own ``fill`` the printed ``l_p``, ``m_p`` stay;
   any other fill recomputes them (unless overridden) from the tank geometry
   with :mod:`tankcar_sim.vehicle.slosh`, and ``m_c`` (body plus fixed liquid at the
   preset fill) changes by the change of fixed liquid mass;
4. derived values (``I_p = m_p l_p^2``, ``m_fixed``, ``W_ext``) unless overridden;
5. with ``creep_from_hertz = 1``: ``f11, f12, f22, f33`` from Hertz contact and
   Kalker's table for the static wheel load of this fill
   (:mod:`tankcar_sim.vehicle.creep`), unless overridden;
6. validation by kind.

Presets: :data:`VEHICLE_PRESETS` names the packaged files (``paper``, the
printed car; ``y25``, a physically credible Y25 tank car);
:func:`preset_path` gives a preset's file.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any


from tankcar_sim.configfile import read_config
from tankcar_sim.vehicle import slosh

__all__ = ['ParamsError', 'PRESET_NAME', 'VehicleParams', 'PARAM_NAMES', 'read_param_table',
           'parse_overrides', 'load_params']

class ParamsError(ValueError):
    """Invalid, missing or unknown vehicle parameter; the message names key and value."""


#: File name of the packaged paper preset.
PRESET_NAME = 'paper_tankcar.yaml'

#: Packaged vehicle presets (``--vehicle NAME``) -> file in ``tankcar_sim/config``.
VEHICLE_PRESETS: dict[str, str] = {'paper': PRESET_NAME, 'y25': 'y25_tankcar.yaml'}

#: Validation classes: name -> (predicate, description).
_KINDS: dict[str, tuple[Any, str]] = {
    'mass': (lambda v: v > 0.0, 'must be > 0'),
    'inertia': (lambda v: v > 0.0, 'must be > 0'),
    'length': (lambda v: v > 0.0, 'must be > 0'),
    'density': (lambda v: v > 0.0, 'must be > 0'),
    'acceleration': (lambda v: v > 0.0, 'must be > 0'),
    'force': (lambda v: v > 0.0, 'must be > 0'),
    'ratio': (lambda v: v > 0.0, 'must be > 0'),
    'stiffness': (lambda v: v >= 0.0, 'must be >= 0'),
    'damping': (lambda v: v >= 0.0, 'must be >= 0'),
    'creep': (lambda v: v >= 0.0, 'must be >= 0'),
    'signed_length': (lambda v: True, ''),
    'fraction': (lambda v: 0.0 < v < 1.0, 'must be in (0, 1)'),
    'angle': (lambda v: 0.0 < v < math.pi / 2, 'must be in (0, pi/2)'),
    'switch': (lambda v: v in (0.0, 1.0), 'must be 0 or 1'),
    'modulus': (lambda v: v > 0.0, 'must be > 0'),
    'poisson': (lambda v: 0.0 <= v <= 0.5, 'must be in [0, 0.5]'),
    'count': (lambda v: v >= 1.0 and float(v).is_integer(), 'must be an integer >= 1'),
}
#: Parameters whose value is a word from the entry's ``choices`` (kind ``choice``), not a number.
CHOICE_PARAMS: dict[str, tuple[str, ...]] = {'contact': ('linear', 'nonlinear')}
_PROVENANCE_FIELD = {'paper': 'source', 'assumption': 'reason', 'derived': 'formula'}
#: Keys added after parameter files were in use: a file without one takes the paper preset's
#: entry (its provenance text says so), so older files keep loading.
LATER_PARAMS: tuple[str, ...] = ('contact_substeps',)
_DERIVED = ('I_p', 'm_fixed', 'W_ext')


@dataclass(frozen=True)
class VehicleParams:
    """Resolved vehicle parameters, all SI (symbols as in the paper).

    Masses ``m_w, m_t, m_c`` (kg; ``m_c`` = car body plus fixed liquid), inertias
    ``I_*`` (kg m^2), lengths (m), stiffnesses ``K_*`` (N/m, per spring),
    dampings ``C_*`` (N s/m, per damper), creep coefficients ``f11, f33`` (N),
    ``f12`` (N m), ``f22`` (N m^2). ``curving_kinematics`` (0/1) switches the
    curve geometry terms of the suspension elements (chord offsets, track
    tangent rotation between bodies) off (paper) or on. ``contact`` is the wheel-rail
    contact model, ``'linear'`` (the paper's linear creep on the tread, Eqs. 1-3) or
    ``'nonlinear'`` (plus flange contact, a lateral spring ``flange_stiffness`` (N/m)
    and damper ``flange_damping`` (N s/m) beyond the clearance, and creep-force
    saturation with ``mu``; :mod:`tankcar_sim.vehicle.contact`), integrated with
    ``contact_substeps`` ETD2RK sub-steps per plant step (an integer >= 1, the
    smallest that passes the convergence study of docs/model.md Sec. 14).
    ``creep_from_hertz`` (0/1):
    0 keeps the file's ``f11 .. f33``, 1 computes them from Hertz and Kalker
    (:mod:`tankcar_sim.vehicle.creep`) for the static wheel load with
    ``rail_head_radius``, ``youngs_modulus``, ``poisson_ratio``.
    ``centre_pivot`` (0/1) adds the centre-bowl connection body-bogie:
    lateral spring/damper ``K_pivot_y``, ``C_pivot_y`` (N/m, N s/m per bogie)
    and the friction-equivalent yaw damper ``C_pivot_yaw`` (N m s/rad per bogie).
    ``provenance`` maps each key to ``paper``,
    ``assumption``, ``derived``, ``fill`` (recomputed from the fill level) or
    ``override``; ``source`` is the file read.
    """

    m_w: float
    m_t: float
    m_c: float
    I_wx: float
    I_wy: float
    I_wz: float
    I_tx: float
    I_tz: float
    I_cx: float
    I_cy: float
    I_cz: float
    r0: float
    a: float
    b1: float
    b2: float
    b3: float
    L1: float
    L2: float
    L_c: float
    h_T: float
    h_c: float
    h_i: float
    semi_wheelbase: float
    tank_radius: float
    tank_length: float
    liquid_density: float
    fill: float
    l_p: float
    m_p: float
    I_p: float
    m_fixed: float
    K_px: float
    K_py: float
    K_pz: float
    C_px: float
    C_py: float
    C_pz: float
    K_sx: float
    K_sy: float
    K_sz: float
    C_sx: float
    C_sy: float
    C_sz: float
    conicity: float
    f11: float
    f12: float
    f22: float
    f33: float
    mu: float
    flange_clearance: float
    flange_angle: float
    yq_limit: float
    g: float
    W_ext: float
    curving_kinematics: float
    flange_stiffness: float
    flange_damping: float
    contact: str
    contact_substeps: float
    creep_from_hertz: float
    rail_head_radius: float
    youngs_modulus: float
    poisson_ratio: float
    centre_pivot: float
    K_pivot_y: float
    C_pivot_y: float
    C_pivot_yaw: float
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)
    source: str = field(default='', compare=False, repr=False)

    @property
    def axle_offsets(self) -> tuple[float, float, float, float]:
        """Distances (m) of wheelsets 1..4 behind wheelset 1.

        Wheelsets sit at ``x = +-L_c +- semi_wheelbase`` from the body centre, so
        the offsets are ``(0, 2 s, 2 L_c, 2 L_c + 2 s)`` with ``s`` the semi-wheelbase.
        """
        s, lc = self.semi_wheelbase, self.L_c
        return (0.0, 2.0 * s, 2.0 * lc, 2.0 * lc + 2.0 * s)

    @property
    def axle_load(self) -> float:
        """Normal load of one wheelset on the rails ``W = W_ext + m_w g`` (N)."""
        return self.W_ext + self.m_w * self.g

    @property
    def wheel_load(self) -> float:
        """Static vertical wheel load ``Q_0 = W / 2`` (N)."""
        return 0.5 * self.axle_load

    def values(self) -> dict[str, float]:
        """Return the numeric parameters as a plain ``{key: value}`` dict (file order)."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name not in ('provenance', 'source') and f.name not in CHOICE_PARAMS}

    def choices(self) -> dict[str, str]:
        """Return the word-valued parameters (:data:`CHOICE_PARAMS`) as ``{key: word}``."""
        return {k: str(getattr(self, k)) for k in CHOICE_PARAMS}

    def digest(self) -> str:
        """SHA-256 hex digest of the resolved values (exact ``repr`` of each float, and the words)."""
        text = json.dumps({k: repr(v) for k, v in sorted({**self.values(), **self.choices()}.items())},
                          sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode()).hexdigest()


def preset_path(name: str) -> Path:
    """Return the packaged parameter file of vehicle preset ``name``.

    Args:
        name: a key of :data:`VEHICLE_PRESETS` (``'paper'``, ``'y25'``).

    Returns:
        Absolute path of the YAML inside the installed package.

    Raises:
        ParamsError: unknown preset (the message lists the known ones).
    """
    if name not in VEHICLE_PRESETS:
        raise ParamsError(f'unknown vehicle preset {name!r}; available: {", ".join(VEHICLE_PRESETS)}')
    return Path(__file__).resolve().parent.parent / 'config' / VEHICLE_PRESETS[name]


PARAM_NAMES: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(VehicleParams) if f.name not in ('provenance', 'source'))


def _nearest(key: str) -> str:
    close = difflib.get_close_matches(key, PARAM_NAMES, n=3, cutoff=0.5)
    return f'; nearest valid keys: {", ".join(close)}' if close else ''


def _as_float(key: str, value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise ParamsError(f'{where}: parameter {key!r} must be a number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParamsError(f'{where}: parameter {key!r} must be a number, got {value!r}') from None
    if not math.isfinite(number):
        raise ParamsError(f'{where}: parameter {key!r} must be finite, got {value!r}')
    return number


def read_param_table(path: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """Read and structurally check a parameter file.

    Args:
        path: YAML file; ``None`` = packaged paper preset.

    Returns:
        ``{key: entry}`` with each entry's ``value``, ``unit``, ``kind``,
        ``provenance`` and its source/reason/formula text.

    Raises:
        ParamsError: unreadable file, unknown or missing keys, entries without
            unit/kind/provenance, unknown kind or provenance.
    """
    doc, where = read_config(path, PRESET_NAME, 'parameter', ParamsError)
    if not isinstance(doc.get('parameters'), dict):
        raise ParamsError(f'{where}: expected a mapping with a "parameters" mapping')
    table = doc['parameters']
    unknown = [k for k in table if k not in PARAM_NAMES]
    if unknown:
        raise ParamsError(f'{where}: unknown parameter {unknown[0]!r}{_nearest(str(unknown[0]))}')
    later = [k for k in LATER_PARAMS if k not in table]
    if later and path is not None:     # a file from before these keys: the paper preset's entries
        preset = read_param_table(None)
        table = dict(table)
        for key in later:
            entry = dict(preset[key])
            field = _PROVENANCE_FIELD[entry['provenance']]
            entry[field] = (f'not in {where} (written before the key existed): the paper preset\'s '
                            f'value. {entry[field]}')
            table[key] = entry
    missing = [k for k in PARAM_NAMES if k not in table]
    if missing:
        raise ParamsError(f'{where}: missing parameter(s) {", ".join(missing)}')
    for key, entry in table.items():
        if not isinstance(entry, dict):
            raise ParamsError(f'{where}: parameter {key!r} must be a mapping with value/unit/'
                              f'kind/provenance, got {entry!r}')
        for required in ('value', 'unit', 'kind', 'provenance'):
            if required not in entry:
                raise ParamsError(f'{where}: parameter {key!r} lacks {required!r}')
        if key in CHOICE_PARAMS:
            if entry['kind'] != 'choice' or tuple(entry.get('choices') or ()) != CHOICE_PARAMS[key]:
                raise ParamsError(f'{where}: parameter {key!r} must have kind choice and choices '
                                  f'{list(CHOICE_PARAMS[key])}, got kind {entry["kind"]!r}, '
                                  f'choices {entry.get("choices")!r}')
        elif entry['kind'] not in _KINDS:
            raise ParamsError(f'{where}: parameter {key!r} has unknown kind {entry["kind"]!r}')
        prov = entry['provenance']
        if prov not in _PROVENANCE_FIELD:
            raise ParamsError(f'{where}: parameter {key!r} has unknown provenance {prov!r} '
                              f'(paper, assumption, derived)')
        if not entry.get(_PROVENANCE_FIELD[prov]):
            raise ParamsError(f'{where}: parameter {key!r} ({prov}) lacks {_PROVENANCE_FIELD[prov]!r}')
    return table


def parse_overrides(items: list[str] | None) -> dict[str, str]:
    """Parse repeated ``--set key=value`` items.

    Args:
        items: strings ``key=value`` (value kept as text; :func:`load_params`
            converts and validates it).

    Returns:
        ``{key: value}``; a later item wins over an earlier one.

    Raises:
        ParamsError: an item without ``=`` or with an empty key or value.
    """
    result: dict[str, str] = {}
    for item in items or []:
        key, sep, value = str(item).partition('=')
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise ParamsError(f'--set expects KEY=VALUE, got {item!r}')
        result[key] = value
    return result


def load_params(path: str | Path | None = None,
                overrides: Mapping[str, str | float] | None = None,
                fill: float | None = None) -> VehicleParams:
    """Load, resolve and validate the vehicle parameters.

    Args:
        path: parameter YAML; ``None`` = packaged paper preset.
        overrides: ``{key: value}`` replacing file values (strings are parsed).
        fill: liquid volume fraction; ``None`` keeps the file's (or overridden) fill.

    Returns:
        The frozen :class:`VehicleParams`.

    Raises:
        ParamsError: unknown key (message lists nearest valid keys), missing key,
            non-number, value outside its kind's range (message names key and
            value), or a fill outside the slosh table.
    """
    table = read_param_table(path)
    where = PRESET_NAME if path is None else str(path)
    values: dict[str, float] = {}
    words: dict[str, str] = {}
    prov: dict[str, str] = {}
    for key, entry in table.items():
        if key in CHOICE_PARAMS:
            words[key] = _as_choice(key, entry['value'], where)
        else:
            values[key] = _as_float(key, entry['value'], where)
        prov[key] = entry['provenance']
    explicit: set[str] = set()
    for key, raw in (overrides or {}).items():
        if key not in PARAM_NAMES:
            raise ParamsError(f'unknown parameter {key!r} in --set{_nearest(key)}')
        if key in CHOICE_PARAMS:
            words[key] = _as_choice(key, raw, '--set')
        else:
            values[key] = _as_float(key, raw, '--set')
        prov[key] = 'override'
        explicit.add(key)
    if fill is not None:
        values['fill'] = _as_float('fill', fill, '--fill')
        prov['fill'] = 'override'
        explicit.add('fill')
    for key in ('fill', 'tank_radius', 'tank_length', 'liquid_density', 'l_p', 'm_p', 'g'):
        _check_kind(key, values[key], table[key]['kind'])

    def liquid_mass(fraction: float) -> float:
        return values['liquid_density'] * fraction * math.pi * values['tank_radius'] ** 2 \
            * values['tank_length']

    preset_fill = _as_float('fill', table['fill']['value'], where)
    if abs(values['fill'] - preset_fill) > 1e-12:
        try:
            pend = slosh.pendulum_from_fill(values['fill'], values['tank_radius'],
                                            values['tank_length'], values['liquid_density'],
                                            values['g'])
        except slosh.SloshError as exc:
            raise ParamsError(f'fill = {values["fill"]!r}: {exc}') from None
        preset_fixed = liquid_mass(preset_fill) - _as_float('m_p', table['m_p']['value'], where)
        for key, new in (('l_p', pend.pendulum_length), ('m_p', pend.pendulum_mass)):
            if key not in explicit:
                values[key], prov[key] = new, 'fill'
        # m_c is body + fixed liquid at the preset fill; move the fixed-liquid part.
        values['m_c'] += (liquid_mass(values['fill']) - values['m_p']) - preset_fixed
        prov['m_c'] = prov['m_c'] if prov['m_c'] == 'override' else 'fill'
    derived = {
        'I_p': lambda: values['m_p'] * values['l_p'] ** 2,
        'm_fixed': lambda: liquid_mass(values['fill']) - values['m_p'],
        'W_ext': lambda: values['g'] * (values['m_c'] + values['m_p'] + 2.0 * values['m_t']) / 4.0,
    }
    for key in _DERIVED:
        if key not in explicit:
            values[key] = float(derived[key]())
            prov[key] = 'derived'
    if values['creep_from_hertz'] == 1.0:
        from tankcar_sim.vehicle import creep
        _check_kind('creep_from_hertz', values['creep_from_hertz'], 'switch')
        # Static wheel load Q_0 = (W_ext + m_w g) / 2 of this fill (W_ext follows m_c, m_p).
        q0 = 0.5 * (values['W_ext'] + values['m_w'] * values['g'])
        try:
            kalker = creep.creep_coefficients(q0, values['r0'], values['rail_head_radius'],
                                              values['youngs_modulus'], values['poisson_ratio'])
        except creep.CreepError as exc:
            raise ParamsError(f'creep coefficients from Hertz/Kalker: {exc}') from None
        for key, new in creep.model_coefficients(kalker).items():
            if key not in explicit:
                values[key], prov[key] = float(new), 'derived'
    for key in PARAM_NAMES:
        if key not in CHOICE_PARAMS:
            _check_kind(key, values[key], table[key]['kind'])
    if values['I_p'] < values['m_p'] * values['l_p'] ** 2 * (1.0 - 1e-9):
        raise ParamsError(
            f'parameter I_p = {values["I_p"]!r} is below m_p l_p^2 = '
            f'{values["m_p"] * values["l_p"] ** 2!r} (inertia about the pivot)')
    return VehicleParams(**values, **words, provenance=MappingProxyType(dict(prov)), source=where)


def _as_choice(key: str, value: Any, where: str) -> str:
    allowed = CHOICE_PARAMS[key]
    if not isinstance(value, str) or value.strip() not in allowed:
        raise ParamsError(f'{where}: parameter {key!r} must be one of {", ".join(allowed)}, got {value!r}')
    return value.strip()


def _check_kind(key: str, value: float, kind: str) -> None:
    ok, text = _KINDS[kind]
    if not ok(value):
        raise ParamsError(f'parameter {key!r} = {value!r} {text} ({kind})')
