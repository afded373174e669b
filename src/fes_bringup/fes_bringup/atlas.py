"""Feasibility atlas, pure core: studies, points, one point's evaluation, bisection, Monte Carlo.

No rclpy and no Dask here (the cluster layer is :mod:`fes_bringup.atlas_cli`): everything a
study does is a plain function of the study and a point, so a test can run it in a loop and a
Dask worker runs exactly the same code.

A study (YAML, :func:`load_study`) names a base subject (profile name or file), a gait bag and
what to vary:

``grid``
    axes with values; every combination is a point (``atlas run``).
``search``
    one axis with a range; ``atlas boundary`` bisects it, for every combination of the grid's
    other axes, to where the verdict of :func:`fes_controller.metrics.feasibility_verdict`
    changes (:class:`Bisection`); ``criterion: tracking`` bisects to where tracking leaves
    the bounds instead (``[verdict, tracking]``: both). A list of muscle (or joint) groups makes
    one search per
    group (``muscles: [hip_flexor, hip_extensor, ...]``: which muscle limits first). Grid axes
    of the search's kind (a grid over strengths beside a strength search) are not combined.
``monte_carlo``
    parameters drawn from the subject's identified 95 % intervals (the profile's
    ``uncertainty`` section written by ``identify``, :mod:`fes_model.profile`), ``samples``
    points (``atlas montecarlo``, :func:`monte_carlo_summary`).

Every point runs the offline closed loop (:func:`fes_controller.offline.run_closed_loop`, the
subject's parameters a run-time input of the compiled code, :mod:`fes_model.parameters`) and
gives one row of :data:`METRIC_COLUMNS` (:func:`evaluate_point`). A point that fails (the plant
diverges, NaN, an invalid parameter set) gives a row with ``status`` ``error`` and its message.

The axes (:data:`AXES`), each applied to the plant (the person) and the controller's model
(``applies_to: both``, the default) or to one of them (``plant``: the person differs from the
model the controller was given, i.e. plant/controller mismatch; ``controller``):

- ``strength_scale``: factor on ``max_torque_nm`` of the ``muscles`` group (default ``all``);
- ``activation_delay_s``: eq. 4 delay of the group, s (a new controller delay pattern is a new
  model structure: compiled once);
- ``activation_pole_hz``: eq. 4 pole of the group, Hz;
- ``passive_stiffness_scale``: factor on the elastic passive moment (eq. 6 terms c1, c3, c5,
  c6, c7; not the damping) of the ``joints`` group (``all``, ``hip``, ``knee``): spasticity;
- ``fatigue_time_constant_s``: the Riener fatigue time constant (needs ``fatigue: true``);
- ``lambda1``, ``lambda2``: the eq. 8 weights of the controller.

With ``fatigue: true`` the plant's muscles fatigue (:class:`fes_model.plant.Plant`, the
controller's model does not) and ``cycles: N`` repeats the gait over N whole cycles; every row
says at which cycle tracking fails (``failure_cycle``: the verdict of that cycle fails, or its
tracking is beyond the bounds and stays beyond to the end).
"""

import csv
from dataclasses import dataclass, field, replace
import hashlib
import itertools
import json
import math
import os
from pathlib import Path
import socket
import time

from fes_controller.controller import MpcController
from fes_controller.metrics import (compute_metrics, FEASIBLE_MAX_DEG, FEASIBLE_RMS_DEG,
                                    feasibility_verdict, JOINT_MUSCLES, SATURATION_LEVEL,
                                    saturated_too_long)
from fes_controller.ocp import ControllerConfigError, MpcSettings
from fes_controller.offline import run_closed_loop
from fes_model.conventions import MUSCLE_NAMES
from fes_model.dynamics import COMPILE_LOG, LegModel
from fes_model.gait import EVENT_HEEL_STRIKE, GaitTrajectory
from fes_model.gait_reference import cycle_samples, cycle_window, load_reference_gait
from fes_model.parameters import PARAMETER_KEYS
from fes_model.plant import Plant
from fes_model.profile import (load_profile, profile_with_overrides, ProfileError,
                               resolve_profile_path, SCHEMA)
import numpy as np
import yaml

from fes_bringup.report import gait_cycles


class StudyError(ValueError):
    """A study file is missing, malformed or has a value outside what is allowed."""


MUSCLE_GROUPS = {
    'all': MUSCLE_NAMES,
    'hip': ('hip_flexor', 'hip_extensor'),
    'knee': ('knee_flexor', 'knee_extensor'),
    'flexors': ('hip_flexor', 'knee_flexor'),
    'extensors': ('hip_extensor', 'knee_extensor'),
    **{name: (name,) for name in MUSCLE_NAMES},
}
JOINT_GROUPS = {'all': ('hip', 'knee'), 'hip': ('hip',), 'knee': ('knee',)}
APPLIES_TO = ('both', 'plant', 'controller')
# The elastic terms of eq. 6 (plus the hyperextension stop) a stiffness scale multiplies.
ELASTIC_TERMS = ('c1_nm', 'c3_nm', 'c5_nm', 'c6_nm_per_rad', 'c7_nm')


@dataclass(frozen=True)
class AxisKind:
    """What an axis varies: its group key, allowed range, unit and whether it is a setting."""

    group: str
    low: float
    high: float
    unit: str
    setting: bool = False
    low_open: bool = False
    # Which end of the axis is the easy one (the boundary search scans from it).
    feasible_end: str = 'high'


# Axis name -> kind (one place: the schema, the error messages and the README table).
AXES = {
    'strength_scale': AxisKind('muscles', 0.0, 5.0, '1 (x the base max_torque_nm)',
                               low_open=True),
    'activation_delay_s': AxisKind('muscles', 0.0, 0.2, 's', feasible_end='low'),
    'activation_pole_hz': AxisKind('muscles', 0.2, 10.0, 'Hz'),
    'passive_stiffness_scale': AxisKind('joints', 0.0, 10.0, '1 (x the base elastic moment)',
                                        feasible_end='low'),
    'fatigue_time_constant_s': AxisKind('', 1.0, 10000.0, 's'),
    'lambda1': AxisKind('', 0.0, 1000.0, '1', setting=True),
    'lambda2': AxisKind('', 0.0, 1000.0, '1', setting=True, feasible_end='low'),
}
_GROUPS = {'muscles': MUSCLE_GROUPS, 'joints': JOINT_GROUPS}
STUDY_KEYS = ('name', 'subject', 'controller_subject', 'gait', 'duration_s', 'cycles',
              'fatigue', 'settings', 'grid', 'search', 'monte_carlo')
_AXIS_KEYS = ('axis', 'muscles', 'joints', 'applies_to', 'values', 'range')
_SEARCH_KEYS = ('axis', 'muscles', 'joints', 'applies_to', 'low', 'high', 'tolerance',
                'feasible_end', 'scan_points', 'criterion')
# What a search bisects: the verdict (a strength limit: errors beyond the bounds while a muscle
# saturates) or tracking within the bounds (errors alone).
CRITERIA = ('verdict', 'tracking')
_MC_KEYS = ('samples', 'seed', 'parameters', 'intervals', 'controller')
MC_CONTROLLER = ('nominal', 'sample')
MAX_POINTS = 100000
# Settings a study may set (MpcSettings fields).
SETTING_KEYS = tuple(MpcSettings.__dataclass_fields__)


@dataclass(frozen=True)
class Axis:
    """One axis of a study: what it varies, on which muscles or joints, for whom, its values."""

    name: str
    group_name: str = 'all'
    applies_to: str = 'both'
    values: tuple = ()

    @property
    def kind(self):
        """The :class:`AxisKind` of this axis."""
        return AXES[self.name]

    @property
    def members(self):
        """The muscles or joints the axis acts on (empty for a setting or a scalar)."""
        return _GROUPS[self.kind.group][self.group_name] if self.kind.group else ()

    @property
    def label(self):
        """Column name of the axis in the results: ``name[group]`` and ``@plant`` etc."""
        text = self.name + (f'[{self.group_name}]' if self.kind.group else '')
        return text + ('' if self.applies_to == 'both' else f'@{self.applies_to}')


@dataclass(frozen=True)
class Search:
    """The boundary search: one axis bisected between ``low`` and ``high`` to ``tolerance``."""

    axis: Axis
    low: float
    high: float
    tolerance: float
    feasible_end: str = 'high'
    scan_points: int = 11
    criterion: str = 'verdict'

    def bisection(self, per_round=1):
        """Return a fresh :class:`Bisection` of this search."""
        return Bisection(self.low, self.high, self.tolerance, per_round, self.feasible_end,
                         self.scan_points)


@dataclass(frozen=True)
class MonteCarlo:
    """Monte Carlo over identified intervals: ``samples`` draws with ``seed``."""

    samples: int
    seed: int
    parameters: tuple = ()
    intervals: tuple = ()
    controller: str = 'nominal'


@dataclass(frozen=True)
class Study:
    """A validated study (see the module docstring for the meaning of each field)."""

    name: str
    subject: str
    controller_subject: str = None
    gait: str = None
    duration_s: float = None
    cycles: int = 1
    fatigue: bool = False
    settings: tuple = ()
    grid: tuple = ()
    searches: tuple = ()
    monte_carlo: MonteCarlo = None
    source: str = ''
    document: dict = field(default=None, compare=False, hash=False)

    def mpc_settings(self, overrides=None):
        """Return the controller settings of the study, with a point's setting overrides."""
        values = dict(self.settings)
        values.update(overrides or {})
        return replace(MpcSettings(), **values).validate()

    def digest(self):
        """Hash of what the study computes (the normalised document, not the file's text)."""
        text = json.dumps(self.document, sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:12]

    def labels(self):
        """Axis labels of the study's points, grid axes then the search axes."""
        labels = [a.label for a in self.grid]
        labels += [s.axis.label for s in self.searches if s.axis.label not in labels]
        return labels


def _fail(source, key, problem):
    raise StudyError(f'{source}: key {key!r}: {problem}')


def _number(source, key, value, low=-math.inf, high=math.inf, unit='', low_open=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(source, key, f'expected a number in {"(" if low_open else "["}{low:g}, {high:g}] '
                           f'{unit}, got {value!r}')
    value = float(value)
    inside = (low < value if low_open else low <= value) and value <= high
    if not math.isfinite(value) or not inside:
        _fail(source, key, f'value {value:g} is outside the allowed range '
                           f'{"(" if low_open else "["}{low:g}, {high:g}] {unit}')
    return value


def _mapping(source, key, value, allowed):
    if not isinstance(value, dict):
        _fail(source, key, f'expected a mapping with keys {", ".join(allowed)}, got '
                           f'{type(value).__name__}')
    for k in value:
        if k not in allowed:
            _fail(source, f'{key}.{k}' if key else k,
                  'unknown key (misspelt?); allowed keys here: ' + ', '.join(allowed))
    return value


def _axis(source, where, data, allowed_keys, need_values=True):
    data = _mapping(source, where, data, allowed_keys)
    name = data.get('axis')
    if name not in AXES:
        _fail(source, f'{where}.axis', f'unknown axis {name!r}; allowed: ' + ', '.join(AXES))
    kind = AXES[name]
    group_name = 'all'
    for group_key in ('muscles', 'joints'):
        if group_key in data:
            if kind.group != group_key:
                _fail(source, f'{where}.{group_key}', f'axis {name} takes no {group_key} group'
                      + (f'; it takes {kind.group}' if kind.group else ''))
            group_name = data[group_key]
            choices = _GROUPS[group_key]
            if group_name not in choices:
                _fail(source, f'{where}.{group_key}', f'unknown group {group_name!r}; allowed: '
                      + ', '.join(choices))
    applies_to = data.get('applies_to', 'both')
    if applies_to not in APPLIES_TO:
        _fail(source, f'{where}.applies_to', f'value {applies_to!r} is not one of: '
              + ', '.join(APPLIES_TO))
    if kind.setting and applies_to != 'both':
        _fail(source, f'{where}.applies_to', f'{name} is a controller setting; it applies to '
                                             'the controller only, leave applies_to out')
    values = ()
    if need_values:
        if ('values' in data) == ('range' in data):
            _fail(source, f'{where}.values', 'give either values: [v1, v2, ...] or range: '
                                             '{start, stop, num}')
        if 'range' in data:
            rng = _mapping(source, f'{where}.range', data['range'], ('start', 'stop', 'num'))
            for k in ('start', 'stop', 'num'):
                if k not in rng:
                    _fail(source, f'{where}.range.{k}', 'missing; a range needs start, stop, num')
            num = rng['num']
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_POINTS:
                _fail(source, f'{where}.range.num', f'expected an integer in [1, {MAX_POINTS}], '
                                                    f'got {num!r}')
            raw = np.linspace(_number(source, f'{where}.range.start', rng['start']),
                              _number(source, f'{where}.range.stop', rng['stop']), num).tolist()
        else:
            raw = data['values']
            if not isinstance(raw, list) or not raw:
                _fail(source, f'{where}.values', f'expected a non-empty list of numbers, got '
                                                 f'{raw!r}')
        values = tuple(_number(source, f'{where}.values[{i}]', v, kind.low, kind.high,
                               kind.unit, kind.low_open) for i, v in enumerate(raw))
        if len(set(values)) != len(values):
            _fail(source, f'{where}.values', 'values repeat; give each value once')
    return Axis(name, group_name, applies_to, values)


def _profile_ref(source, key, value):
    if not isinstance(value, str) or not value.strip():
        _fail(source, key, 'expected a profile name (able_bodied, paraplegic_t10) or a YAML '
                           f'path, got {value!r}')
    value = value.strip()
    if os.sep in value or value.endswith(('.yaml', '.yml')):
        path = Path(value)
        if not path.is_absolute() and source not in ('<dict>', ''):
            path = Path(source).parent / path
        value = str(path)
    try:
        load_profile(value)
    except ProfileError as exc:
        _fail(source, key, str(exc))
    return value


def study_from_dict(data, source='<dict>'):
    """Validate a study document (the YAML layout) and return a :class:`Study`.

    Raises
    ------
    StudyError
        Naming the key and the allowed values.
    """
    data = _mapping(source, '', data, STUDY_KEYS)
    if 'subject' not in data:
        _fail(source, 'subject', 'missing; name the base subject (profile name or YAML path)')
    subject = _profile_ref(source, 'subject', data['subject'])
    controller = data.get('controller_subject')
    if controller is not None:
        controller = _profile_ref(source, 'controller_subject', controller)
    gait = data.get('gait')
    if gait is not None:
        if not isinstance(gait, str) or not gait.strip():
            _fail(source, 'gait', f'expected the path of a gait bag, got {gait!r}')
        path = Path(gait)
        if not path.is_absolute() and source not in ('<dict>', ''):
            path = Path(source).parent / path
        if not path.exists():
            _fail(source, 'gait', f'no gait bag at {path}; give a rosbag2 directory with '
                                  'fes_msgs/GaitReference on /fes/gait_reference, or leave gait '
                                  'out for the shipped reference gait')
        gait = str(path)
    duration = data.get('duration_s')
    if duration is not None:
        duration = _number(source, 'duration_s', duration, 0.0, 3600.0, 's', low_open=True)
    cycles = data.get('cycles', 1)
    if isinstance(cycles, bool) or not isinstance(cycles, int) or not 1 <= cycles <= 1000:
        _fail(source, 'cycles', f'expected an integer in [1, 1000] (whole gait cycles), got '
                                f'{cycles!r}')
    if cycles > 1 and duration is not None:
        _fail(source, 'duration_s', 'give either cycles (the gait repeated) or duration_s')
    fatigue = data.get('fatigue', False)
    if not isinstance(fatigue, bool):
        _fail(source, 'fatigue', f'expected true or false, got {fatigue!r}')
    settings = _mapping(source, 'settings', data.get('settings') or {}, SETTING_KEYS)
    try:
        replace(MpcSettings(), **settings).validate()
    except (ControllerConfigError, TypeError, ValueError) as exc:
        _fail(source, 'settings', str(exc))
    grid_data = data.get('grid') or []
    if not isinstance(grid_data, list):
        _fail(source, 'grid', f'expected a list of axes, got {type(grid_data).__name__}')
    grid = tuple(_axis(source, f'grid[{i}]', a, _AXIS_KEYS) for i, a in enumerate(grid_data))
    labels = [a.label for a in grid]
    if len(set(labels)) != len(labels):
        _fail(source, 'grid', 'an axis repeats (same axis, group and applies_to); give it once')
    n_points = math.prod(len(a.values) for a in grid) if grid else 0
    if n_points > MAX_POINTS:
        _fail(source, 'grid', f'{n_points} points; at most {MAX_POINTS}')
    searches = ()
    if data.get('search') is not None:
        sdata = _mapping(source, 'search', data['search'], _SEARCH_KEYS)
        groups = {k: sdata[k] for k in ('muscles', 'joints') if isinstance(sdata.get(k), list)}
        if groups:
            (group_key, names), = groups.items()
            if not names:
                _fail(source, f'search.{group_key}', 'empty list; name one group or more')
            axes = tuple(_axis(source, 'search', dict(sdata, **{group_key: g}), _SEARCH_KEYS,
                               need_values=False) for g in names)
        else:
            axes = (_axis(source, 'search', sdata, _SEARCH_KEYS, need_values=False),)
        axis = axes[0]
        kind = axis.kind
        for k in ('low', 'high'):
            if k not in sdata:
                _fail(source, f'search.{k}', f'missing; the search range of {axis.name}')
        low = _number(source, 'search.low', sdata['low'], kind.low, kind.high, kind.unit,
                      kind.low_open)
        high = _number(source, 'search.high', sdata['high'], kind.low, kind.high, kind.unit,
                       kind.low_open)
        if not low < high:
            _fail(source, 'search.high', f'{high:g} must be greater than low {low:g}')
        tol = _number(source, 'search.tolerance', sdata.get('tolerance', 0.01), 0.0,
                      high - low, kind.unit, low_open=True)
        end = sdata.get('feasible_end', kind.feasible_end)
        if end not in ('high', 'low'):
            _fail(source, 'search.feasible_end', f'value {end!r} is not one of: high, low')
        scan = sdata.get('scan_points', 11)
        if isinstance(scan, bool) or not isinstance(scan, int) or not 2 <= scan <= 1000:
            _fail(source, 'search.scan_points', f'expected an integer in [2, 1000], got {scan!r}')
        criteria = sdata.get('criterion', 'verdict')
        criteria = criteria if isinstance(criteria, list) else [criteria]
        for c in criteria:
            if c not in CRITERIA:
                _fail(source, 'search.criterion', f'value {c!r} is not one of: '
                      + ', '.join(CRITERIA))
        searches = tuple(Search(a, low, high, tol, end, scan, c) for c in criteria for a in axes)
        if len({(s.axis.label, s.criterion) for s in searches}) != len(searches):
            _fail(source, 'search', 'a group or criterion repeats; give each once')
    mc = None
    if data.get('monte_carlo') is not None:
        mc = _monte_carlo(source, data['monte_carlo'], subject)
    for axis in grid + tuple(s.axis for s in searches):
        if axis.name == 'fatigue_time_constant_s' and not fatigue:
            _fail(source, 'fatigue', f'axis {axis.name} needs fatigue: true')
    name = data.get('name') or (Path(source).stem if source not in ('<dict>', '') else 'study')
    if not isinstance(name, str):
        _fail(source, 'name', f'expected a string, got {name!r}')
    document = {'name': name, 'subject': subject, 'controller_subject': controller,
                'gait': gait, 'duration_s': duration, 'cycles': cycles, 'fatigue': fatigue,
                'settings': dict(sorted(settings.items())),
                'grid': [_axis_document(a) for a in grid],
                'search': [dict(_axis_document(s.axis), low=s.low, high=s.high,
                                tolerance=s.tolerance, feasible_end=s.feasible_end,
                                scan_points=s.scan_points, criterion=s.criterion)
                           for s in searches],
                'monte_carlo': None if mc is None else {
                    'samples': mc.samples, 'seed': mc.seed, 'parameters': list(mc.parameters),
                    'intervals': {k: [lo, hi] for k, lo, hi in mc.intervals},
                    'controller': mc.controller}}
    return Study(name=name, subject=subject, controller_subject=controller, gait=gait,
                 duration_s=duration, cycles=cycles, fatigue=fatigue,
                 settings=tuple(sorted(settings.items())), grid=grid, searches=searches,
                 monte_carlo=mc, source=str(source), document=document)


def _axis_document(axis):
    out = {'axis': axis.name, 'applies_to': axis.applies_to, 'values': list(axis.values)}
    if axis.kind.group:
        out[axis.kind.group] = axis.group_name
    return out


def _monte_carlo(source, data, subject):
    data = _mapping(source, 'monte_carlo', data, _MC_KEYS)
    samples = data.get('samples', 100)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= \
            MAX_POINTS:
        _fail(source, 'monte_carlo.samples', f'expected an integer in [1, {MAX_POINTS}], got '
                                             f'{samples!r}')
    seed = data.get('seed', 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        _fail(source, 'monte_carlo.seed', f'expected an integer >= 0, got {seed!r}')
    controller = data.get('controller', 'nominal')
    if controller not in MC_CONTROLLER:
        _fail(source, 'monte_carlo.controller', f'value {controller!r} is not one of: '
              + ', '.join(MC_CONTROLLER))
    intervals = []
    extra = _mapping(source, 'monte_carlo.intervals', data.get('intervals') or {},
                     PARAMETER_KEYS)
    for key, pair in extra.items():
        where = f'monte_carlo.intervals.{key}'
        if not isinstance(pair, list) or len(pair) != 2:
            _fail(source, where, f'expected [low, high], got {pair!r}')
        low, high = (_number(source, where, v) for v in pair)
        if not low < high:
            _fail(source, where, f'low {low:g} must be below high {high:g}')
        intervals.append((key, low, high))
    known = set(load_profile(subject).intervals()) | {k for k, _, _ in intervals}
    usable = sorted(k for k in known if k in PARAMETER_KEYS)
    parameters = data.get('parameters', 'identified')
    if parameters == 'identified':
        parameters = usable
    if not isinstance(parameters, list) or not all(isinstance(p, str) for p in parameters):
        _fail(source, 'monte_carlo.parameters', "expected 'identified' or a list of dotted keys")
    for key in parameters:
        if key not in usable:
            _fail(source, 'monte_carlo.parameters', f'{key!r} has no interval; allowed (model '
                  'parameters with an interval in the subject profile or in monte_carlo.'
                  'intervals): ' + (', '.join(usable) or 'none: identify the subject first'))
    if not parameters:
        _fail(source, 'monte_carlo.parameters', 'no model parameter has an interval: the '
              "subject profile has no 'uncertainty' section (identify writes it) and "
              'monte_carlo.intervals is empty')
    return MonteCarlo(samples, seed, tuple(parameters), tuple(sorted(intervals)), controller)


def load_study(path):
    """Read and validate a study YAML file (raises :class:`StudyError`)."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f'study file {path} does not exist')
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise StudyError(f'{path}: not valid YAML ({exc}); fix the syntax') from exc
    if data is None:
        raise StudyError(f'{path}: the file is empty')
    return study_from_dict(data, source=str(path))


# ---------------------------------------------------------------------------------------------
# Points
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Point:
    """One evaluation: ``values`` are (label, value) pairs; ``kind`` grid, search or montecarlo.

    For a Monte Carlo point the labels are the dotted profile keys of the sampled parameters.
    """

    kind: str
    values: tuple

    @property
    def point_id(self):
        """Stable identifier (the kind and the values), the key for ``--resume``."""
        body = ';'.join(f'{label}={value!r}' for label, value in self.values)
        return f'{self.kind}:{body}'


def _round(value):
    return float(f'{float(value):.12g}')


def grid_points(study):
    """Every combination of the grid's values, in order (the last axis varies fastest)."""
    if not study.grid:
        return []
    labels = [a.label for a in study.grid]
    return [Point('grid', tuple(zip(labels, (_round(v) for v in combo))))
            for combo in itertools.product(*(a.values for a in study.grid))]


def search_tasks(study):
    """Return the searches to run: (search, combination of the grid's other axes) pairs."""
    if not study.searches:
        raise StudyError(f"{study.source}: key 'search': missing; atlas boundary needs a search "
                         'section (axis, low, high, tolerance)')
    return [(s, combo) for s in study.searches for combo in search_combinations(study, s)]


def search_combinations(study, search):
    """Return the combinations of the grid's axes of another kind than the search's axis.

    A search of ``strength_scale`` (any group) runs once per combination of the grid's other
    axes (a delay, a weight, ...), not per value of a grid over strengths.
    """
    others = [a for a in study.grid if a.name != search.axis.name]
    labels = [a.label for a in others]
    return [tuple(zip(labels, (_round(v) for v in combo)))
            for combo in itertools.product(*(a.values for a in others))]


def search_point(search, combination, x):
    """Return the point of a search: the combination's values and the search axis at ``x``."""
    return Point('search', tuple(combination) + ((search.axis.label, _round(x)),))


def _schema_range(key):
    node = SCHEMA
    for part in key.split('.'):
        node = node[part]
    return node[0], node[1]


def monte_carlo_points(study):
    """Draw ``samples`` points from the intervals (normal, sigma = interval / 3.92, in range).

    Each parameter is drawn independently (the profile keeps no covariances) from a normal
    distribution around the profile's value with the standard error of its fit (or, for an
    interval given in the study, centre and half-width / 1.96), redrawn while outside the
    profile schema's range.
    """
    mc = study.monte_carlo
    if mc is None:
        raise StudyError(f"{study.source}: key 'monte_carlo': missing; atlas montecarlo needs a "
                         'monte_carlo section (samples, seed, parameters)')
    profile = load_profile(study.subject)
    known = profile.intervals()
    extra = {k: (lo, hi) for k, lo, hi in mc.intervals}
    data = profile.to_dict()
    centre, sigma = [], []
    for key in mc.parameters:
        if key in extra:
            lo, hi = extra[key]
            centre.append(0.5 * (lo + hi))
            sigma.append((hi - lo) / (2 * 1.959963984540054))
        else:
            node = data
            for part in key.split('.'):
                node = node[part]
            centre.append(float(node))
            sigma.append(known[key].std_error)
    rng = np.random.default_rng(mc.seed)
    points = []
    for i in range(mc.samples):
        values = []
        for key, c, s in zip(mc.parameters, centre, sigma):
            lo, hi = _schema_range(key)
            v = rng.normal(c, s)
            for _ in range(100):
                if lo <= v <= hi and not (key.endswith('a2_per_rad2') and v >= 0):
                    break
                v = rng.normal(c, s)
            values.append((key, _round(min(max(v, lo), hi))))
        points.append(Point('montecarlo', (('sample', float(i)),) + tuple(values)))
    return points


# ---------------------------------------------------------------------------------------------
# A point as profiles and settings
# ---------------------------------------------------------------------------------------------

def _axis_by_label(study):
    axes = {a.label: a for a in study.grid}
    for search in study.searches:
        axes[search.axis.label] = search.axis
    return axes


def _apply_axis(axis, value, current, lookup):
    """Write the overrides of one axis value into ``current`` (dotted key -> value)."""
    def get(key):
        return current[key] if key in current else lookup(key)

    if axis.name == 'strength_scale':
        for m in axis.members:
            key = f'muscles.{m}.max_torque_nm'
            current[key] = get(key) * value
    elif axis.name == 'activation_delay_s':
        for m in axis.members:
            current[f'muscles.{m}.activation.delay_s'] = value
    elif axis.name == 'activation_pole_hz':
        for m in axis.members:
            current[f'muscles.{m}.activation.pole_hz'] = value
    elif axis.name == 'passive_stiffness_scale':
        for joint in axis.members:
            for term in ELASTIC_TERMS:
                key = f'passive.{joint}.{term}'
                current[key] = get(key) * value
    elif axis.name == 'fatigue_time_constant_s':
        current['fatigue.fatigue_time_constant_s'] = value


# Base profiles of this process (a worker parses each file once): (path, mtime) -> profile.
_PROFILES = {}


def base_profile(name_or_path):
    """Return the profile of a study's subject, loaded once per process (and file version)."""
    path = resolve_profile_path(name_or_path)
    key = (str(path), path.stat().st_mtime_ns)
    if key not in _PROFILES:
        _PROFILES[key] = load_profile(path)
    return _PROFILES[key]


def realize(study, point):
    """Return ``(plant profile, controller profile, MpcSettings)`` of a point.

    Raises ``ProfileError`` when the point's values make an invalid profile (recorded as the
    point's error by :func:`evaluate_point`).
    """
    base_plant = base_profile(study.subject)
    base_controller = (base_profile(study.controller_subject) if study.controller_subject
                       else base_plant)
    overrides = {'plant': {}, 'controller': {}}
    setting_overrides = {}
    if point.kind == 'montecarlo':
        sampled = {k: v for k, v in point.values if k != 'sample'}
        overrides['plant'].update(sampled)
        if study.monte_carlo.controller == 'sample':
            overrides['controller'].update(sampled)
    else:
        axes = _axis_by_label(study)
        for label, value in point.values:
            axis = axes[label]
            if axis.kind.setting:
                setting_overrides[axis.name] = value
                continue
            for who, base in (('plant', base_plant), ('controller', base_controller)):
                if axis.applies_to in ('both', who):
                    _apply_axis(axis, value, overrides[who], _getter(base))
    plant = (profile_with_overrides(base_plant, overrides['plant'], name=base_plant.name)
             if overrides['plant'] else base_plant)
    controller = (profile_with_overrides(base_controller, overrides['controller'],
                                         name=base_controller.name)
                  if overrides['controller'] else base_controller)
    return plant, controller, study.mpc_settings(setting_overrides)


def _getter(profile):
    data = profile.to_dict()

    def get(dotted):
        node = data
        for part in dotted.split('.'):
            node = node[part]
        return float(node)
    return get


def structure_key(study, point):
    """Return what the compiled code of a point depends on (its model structure).

    The controller's delay pattern, the settings that shape the code and the plant's fatigue:
    points of one key compile nothing new.
    """
    _, controller, s = realize(study, point)
    substep = s.step_s / s.substeps
    delays = tuple(int(round((m.delay_s + s.command_latency_s) / substep))
                   for m in controller.muscles)
    return (s.model, s.solver, s.step_s, s.substeps, s.horizon_steps, s.compile_c, delays,
            study.fatigue)


# ---------------------------------------------------------------------------------------------
# The gait of a study
# ---------------------------------------------------------------------------------------------

def repeat_gait(trajectory, cycles):
    """Return the gait repeated over ``cycles`` whole cycles after its lead-in.

    The recording's samples before its first heel strike are kept as the lead-in (the
    controller starts in swing, not at a loading response with the muscles at rest); the unit
    repeated is the span from the first to the last heel strike of the recording
    (:func:`fes_model.gait_reference.cycle_window`: it wraps without a jump); the result ends at
    the ``cycles``-th heel strike after the lead-in.
    """
    strikes = trajectory.time_s[(np.asarray(trajectory.events) & EVENT_HEEL_STRIKE) > 0]
    if len(strikes) < 2:
        raise StudyError(f'the gait {trajectory.source} has fewer than two heel strikes: it '
                         'cannot be repeated over cycles; use cycles: 1')
    start, period = cycle_window(trajectory)
    per_unit = len(strikes) - 1
    units = int(math.ceil(cycles / per_unit))
    t = trajectory.time_s
    lead, index = cycle_samples(trajectory)
    last = np.flatnonzero(t >= start + period - 1e-9)[0]
    times = np.concatenate([t[lead]] + [t[index] + r * period for r in range(units)]
                           + [[start + units * period]])
    source_index = np.concatenate([lead] + [index] * units + [[last]])
    values = {name: np.asarray(getattr(trajectory, name))[source_index]
              for name in GaitTrajectory.array_names()[1:]}
    heel = gait_cycles(times, np.asarray(values['events']).astype(int))[0]
    keep = times <= heel[min(cycles, len(heel) - 1)] + 1e-9
    return GaitTrajectory(time_s=times[keep], source=f'{trajectory.source} x{cycles} cycles',
                          metadata=dict(trajectory.metadata),
                          **{name: value[keep] for name, value in values.items()})


# Gaits of this process (a worker loads each once): (path, cycles) -> GaitTrajectory.
_GAITS = {}


def study_gait(study):
    """Return the study's gait (its bag, repeated when ``cycles > 1``), loaded once per process."""
    key = (study.gait, study.cycles)
    if key not in _GAITS:
        gait = load_reference_gait(study.gait)
        _GAITS[key] = repeat_gait(gait, study.cycles) if study.cycles > 1 else gait
    return _GAITS[key]


# ---------------------------------------------------------------------------------------------
# Evaluation of one point
# ---------------------------------------------------------------------------------------------

METRIC_COLUMNS = (
    ('status', 'ok, or error (the point failed: see error)'),
    ('error', 'the failure of a point that did not run to its end'),
    ('feasible', 'verdict of fes_controller.metrics.FEASIBILITY_RULE (1 feasible, 0 not)'),
    ('tracking_within_bounds', '1 when both joints track within the bounds'),
    ('limiting_muscle', 'of an infeasible point: the most saturated muscle of a joint beyond '
                        'its bound'),
    ('first_saturated_muscle', 'the muscle whose excitation first reaches the saturation level'),
    ('first_saturation_time_s', 'when it does, s from the start'),
    ('most_saturated_muscle', 'the muscle with the largest time at saturation'),
    ('reason', 'the verdict in words'),
    ('rms_hip_deg', 'RMS hip error, deg'), ('rms_knee_deg', 'RMS knee error, deg'),
    ('max_hip_deg', 'maximum hip error, deg'), ('max_knee_deg', 'maximum knee error, deg'),
    *((f'saturation_{m}', f'fraction of time with the {m} excitation >= 0.99')
      for m in MUSCLE_NAMES),
    ('mean_excitation', 'mean excitation over time and muscles'),
    *((f'mean_excitation_{m}', f'mean {m} excitation') for m in MUSCLE_NAMES),
    *((f'max_excitation_{m}', f'peak {m} excitation') for m in MUSCLE_NAMES),
    ('cost_hip', 'eq. 8 hip term, s'), ('cost_knee', 'eq. 8 knee term, s'),
    ('cost_excitation', 'eq. 8 effort term, s'), ('cost_total', 'eq. 8 total, s'),
    ('solver_failures', 'control steps whose solve failed'),
    ('cycles_run', 'whole gait cycles (heel strike to heel strike) in the run'),
    ('failure_cycle', 'first cycle (1-based) at which tracking fails: the earlier of the two '
                      'below; empty: none'),
    ('verdict_failure_cycle', 'first cycle whose verdict (on its own samples) is not feasible'),
    ('tracking_lost_cycle', 'first cycle from which every cycle tracks beyond the bounds (RMS '
                            '> 5 deg or max > 15 deg at the hip or knee): lost for good'),
    ('cycle_rms_knee_deg', 'RMS knee error of each cycle, deg (JSON list)'),
    *((f'fitness_{m}', f'{m} fitness at the end (fatigue; 1 fresh)') for m in MUSCLE_NAMES),
    ('duration_s', 'simulated time, s'), ('wall_time_s', 'time the point took, s'),
    ('compiles', 'gcc runs during the point (0: its structure was compiled already)'),
    ('worker', 'host:pid of the process that ran it'),
)
METRIC_NAMES = tuple(name for name, _ in METRIC_COLUMNS)


class PointFailed(RuntimeError):
    """The closed loop of a point did not give a usable run (divergence, NaN)."""


def _first_nonfinite(run):
    for key in ('hip', 'knee', 'excitation'):
        values = np.asarray(run[key], dtype=float).reshape(len(run['time_s']), -1)
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            t = run['time_s'][np.argmax(bad)] - run['time_s'][0]
            raise PointFailed(f'diverged: the {key} is not finite from t = {t:.2f} s')


def limiting_muscle(metrics):
    """Return the muscle that makes a run infeasible, by the verdict's rule ('' if feasible)."""
    best, best_sat = '', 0.0
    for joint, muscles in JOINT_MUSCLES.items():
        beyond = (metrics[f'rms_{joint}_deg'] > FEASIBLE_RMS_DEG
                  or metrics[f'max_{joint}_deg'] > FEASIBLE_MAX_DEG)
        for m in muscles:
            sat = metrics['saturation_fraction'][m]
            if beyond and saturated_too_long(sat) and sat > best_sat:
                best, best_sat = m, sat
    return best


def cycle_verdicts(run, trajectory):
    """Per gait cycle (heel strike to heel strike): ``(metrics, verdict)`` of its samples."""
    heel, _ = gait_cycles(trajectory.time_s, np.asarray(trajectory.events).astype(int))
    t = run['time_s']
    out = []
    for a, b in zip(heel[:-1], heel[1:]):
        sel = (t >= a - 1e-9) & (t < b - 1e-9)
        if sel.sum() < 2:
            continue
        m = compute_metrics(t[sel], run['hip_des'][sel], run['hip'][sel], run['knee_des'][sel],
                            run['knee'][sel], run['excitation'][sel],
                            hip_max=trajectory.hip_angle_max_rad,
                            knee_max=trajectory.knee_angle_max_rad)
        out.append((m, feasibility_verdict(m)))
    return out


def run_metrics(run, trajectory, plant):
    """Return the metric columns of a finished closed-loop run (``run_closed_loop``'s result)."""
    _first_nonfinite(run)
    m = run['metrics']
    v = run['verdict']
    exc = np.asarray(run['excitation'])
    t = run['time_s'] - run['time_s'][0]
    hits = [(float(t[np.argmax(exc[:, i] >= SATURATION_LEVEL)]), -m['saturation_fraction'][n], n)
            for i, n in enumerate(MUSCLE_NAMES) if (exc[:, i] >= SATURATION_LEVEL).any()]
    first = min(hits) if hits else None
    sat = m['saturation_fraction']
    cycles = cycle_verdicts(run, trajectory)
    verdict_cycle = next((i + 1 for i, (_, cv) in enumerate(cycles) if not cv['feasible']),
                         None)
    beyond = [not cv['tracking_within_bounds'] for _, cv in cycles]
    lost = next((i + 1 for i in range(len(beyond)) if all(beyond[i:])), None)
    failure = min((c for c in (verdict_cycle, lost) if c is not None), default='')
    row = {
        'status': 'ok', 'error': '', 'feasible': int(v['feasible']),
        'tracking_within_bounds': int(v['tracking_within_bounds']),
        'limiting_muscle': limiting_muscle(m),
        'first_saturated_muscle': first[2] if first else '',
        'first_saturation_time_s': first[0] if first else '',
        'most_saturated_muscle': max(sat, key=sat.get) if max(sat.values()) > 0 else '',
        'reason': v['reason'],
        'mean_excitation': m['mean_excitation'],
        'solver_failures': int(run['failures']),
        'cycles_run': len(cycles), 'failure_cycle': failure,
        'verdict_failure_cycle': '' if verdict_cycle is None else verdict_cycle,
        'tracking_lost_cycle': '' if lost is None else lost,
        'cycle_rms_knee_deg': json.dumps([round(cm['rms_knee_deg'], 4) for cm, _ in cycles]),
        'duration_s': m['duration_s'],
    }
    for key in ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg', 'cost_hip',
                'cost_knee', 'cost_excitation', 'cost_total'):
        row[key] = m[key]
    fitness = plant.fitness
    for i, name in enumerate(MUSCLE_NAMES):
        row[f'saturation_{name}'] = sat[name]
        row[f'mean_excitation_{name}'] = m['mean_excitation_per_muscle'][name]
        row[f'max_excitation_{name}'] = float(np.max(exc[:, i]))
        row[f'fitness_{name}'] = float(fitness[i])
    return row


def worker_name():
    """``host:pid`` of this process."""
    return f'{socket.gethostname()}:{os.getpid()}'


def evaluate_point(study, point):
    """Run one point's closed loop; return its row (point columns and every metric).

    Never raises for a point that fails: its row has ``status`` ``error`` and the message.
    """
    start = time.perf_counter()
    compiled = len(COMPILE_LOG)
    row = {'point_id': point.point_id, 'kind': point.kind, **dict(point.values)}
    try:
        plant_profile, controller_profile, settings = realize(study, point)
        gait = study_gait(study)
        plant = Plant(plant_profile, fatigue=study.fatigue)
        run = run_closed_loop(None, None, gait, duration_s=study.duration_s, settings=settings,
                              plant=plant, controller=_controller(controller_profile, settings))
        row.update(run_metrics(run, gait, plant))
    except Exception as exc:  # noqa: BLE001 - a failing point is recorded, never fatal
        row.update({'status': 'error', 'error': f'{type(exc).__name__}: {exc}'})
    row.update({'wall_time_s': time.perf_counter() - start,
                'compiles': len(COMPILE_LOG) - compiled, 'worker': worker_name()})
    return row


def evaluate_points(study, points):
    """Run several points in one task; return their rows in order (see :func:`evaluate_point`)."""
    return [evaluate_point(study, point) for point in points]


def guided_chunks(items, workers):
    """Split ``items`` into tasks that shrink as the study ends (guided scheduling).

    Each chunk holds a ``1 / (2 * workers)`` share of what is left (at least one item): few
    tasks while there is much to do (Dask's per-task cost is paid per chunk), single items at
    the end, so that no worker waits long for another's last chunk.
    """
    items = list(items)
    workers = max(1, int(workers))
    chunks = []
    while items:
        size = max(1, len(items) // (2 * workers))
        chunks.append(items[:size])
        items = items[size:]
    return chunks


def _controller(profile, settings):
    return MpcController(LegModel(profile), settings)


def warm_up(study, points):
    """Build (and compile, when not cached) the structure of each distinct key among ``points``.

    Returns the gcc runs of this call: a list of (library name, seconds).
    """
    compiled = len(COMPILE_LOG)
    seen = set()
    for point in points:
        try:
            key = structure_key(study, point)
        except (ProfileError, ValueError):
            continue
        if key in seen:
            continue
        seen.add(key)
        plant_profile, controller_profile, settings = realize(study, point)
        gait = study_gait(study)
        plant = Plant(plant_profile, fatigue=study.fatigue)
        try:
            run_closed_loop(None, None, gait, duration_s=3 * settings.step_s, settings=settings,
                            plant=plant, controller=_controller(controller_profile, settings))
        except Exception:  # noqa: BLE001 - the point itself records its failure later
            pass
    return list(COMPILE_LOG[compiled:])


def representatives(study, points):
    """One point per model structure among ``points`` (the points that compile)."""
    reps = {}
    for point in points:
        try:
            reps.setdefault(structure_key(study, point), point)
        except (ProfileError, ValueError):
            continue
    return list(reps.values())


# ---------------------------------------------------------------------------------------------
# Boundary search
# ---------------------------------------------------------------------------------------------

class Bisection:
    """Where the verdict changes along one axis, to within ``tolerance`` (pure state machine).

    The first round scans ``scan_points`` equally spaced values (ends included). From the
    feasible end (``high`` for a strength: where a weaker person first turns infeasible) the
    first value whose verdict is not feasible and its neighbour bracket the boundary; each
    further round evaluates ``per_round`` values equally spaced inside the bracket (one:
    bisection; more, in parallel: the bracket shrinks ``per_round + 1`` times a round) and
    keeps the sub-interval of the first change seen from the feasible end. Far from the
    boundary the verdict may change back (a collapsed leg the controller gives up on is
    "feasible" by the rule: errors without saturation); the answer is the boundary nearest the
    feasible end and ``monotone`` says whether the verdicts changed more than once. A failed
    point counts as not feasible. An infeasible range narrower than the scan spacing can be
    missed (``scan_points`` sets the spacing).
    """

    def __init__(self, low, high, tolerance, per_round=1, feasible_end='high', scan_points=11):
        if not low < high or not tolerance > 0:
            raise ValueError(f'need low < high and tolerance > 0, got {low}, {high}, {tolerance}')
        if feasible_end not in ('high', 'low'):
            raise ValueError(f"feasible_end must be 'high' or 'low', got {feasible_end!r}")
        self.low, self.high, self.tolerance = float(low), float(high), float(tolerance)
        self.per_round = max(1, int(per_round))
        self.feasible_end = feasible_end
        self.verdicts = {}
        self.rows = {}
        self.bracket = None
        self.monotone = True
        self.rounds = 0
        self.status = 'running'
        self._pending = sorted({_round(x) for x in np.linspace(low, high, max(2, scan_points))})

    def _settle(self):
        while self.status == 'running' and all(x in self.verdicts for x in self._pending):
            self._advance()

    def next_points(self):
        """Return the values of the current round not evaluated yet (empty when done)."""
        self._settle()
        if self.status != 'running':
            return []
        return [x for x in self._pending if x not in self.verdicts]

    def record(self, x, feasible, row=None):
        """Record the verdict of the point at ``x`` (None: the point failed)."""
        x = _round(x)
        self.verdicts[x] = bool(feasible) if feasible is not None else False
        self.rows[x] = row

    def _from_feasible_end(self, xs):
        return sorted(xs, reverse=self.feasible_end == 'high')

    def _advance(self):
        self.rounds += 1
        every = self._from_feasible_end(self.verdicts)
        changes = sum(self.verdicts[a] != self.verdicts[b] for a, b in zip(every, every[1:]))
        self.monotone = changes <= 1
        inside = every if self.bracket is None else [
            x for x in every if self.bracket[0] <= x <= self.bracket[1]]
        if self.bracket is None and not self.verdicts[inside[0]]:
            self.status = 'infeasible_over_range'
            return
        change = next((i for i in range(1, len(inside))
                       if self.verdicts[inside[i]] != self.verdicts[inside[i - 1]]), None)
        if change is None:
            self.status = 'feasible_over_range'
            return
        self.bracket = tuple(sorted((inside[change - 1], inside[change])))
        lo, hi = self.bracket
        if hi - lo <= self.tolerance * (1 + 1e-9):
            self.status = 'found'
            self._pending = []
            return
        k = self.per_round
        self._pending = [_round(lo + (hi - lo) * j / (k + 1)) for j in range(1, k + 1)]

    @property
    def done(self):
        """True once the search has its answer."""
        self._settle()
        return self.status != 'running'

    def result(self):
        """Return the answer: boundary, bracket, feasible end, limiting muscle, counts."""
        out = {'status': self.status, 'evaluations': len(self.verdicts),
               'rounds': self.rounds, 'monotone': self.monotone,
               'feasible_end': self.feasible_end, 'tolerance': self.tolerance,
               'low': self.low, 'high': self.high}
        if self.status == 'found':
            lo, hi = self.bracket
            infeasible = lo if self.feasible_end == 'high' else hi
            row = self.rows.get(infeasible) or {}
            out.update({'boundary': 0.5 * (lo + hi), 'bracket': [lo, hi],
                        'limiting_muscle': row.get('limiting_muscle', ''),
                        'infeasible_reason': row.get('reason') or row.get('error', '')})
        return out


def bisect(evaluate, low, high, tolerance, per_round=1, feasible_end='high', scan_points=11):
    """Run a :class:`Bisection` with a plain function ``evaluate(x) -> (feasible, row)``."""
    search = Bisection(low, high, tolerance, per_round, feasible_end, scan_points)
    while not search.done:
        for x in search.next_points():
            search.record(x, *evaluate(x))
    return search


# ---------------------------------------------------------------------------------------------
# Monte Carlo summary
# ---------------------------------------------------------------------------------------------

QUANTILES = (0.05, 0.5, 0.95)


def wilson_interval(successes, n, z=1.959963984540054):
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (float('nan'), float('nan'))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def monte_carlo_summary(rows):
    """Probability of a feasible gait (with its 95 % interval) and the error quantiles.

    A failed point counts as not feasible (the person could not walk the gait).
    """
    rows = [r for r in rows if r.get('kind') == 'montecarlo']
    n = len(rows)
    ok = [r for r in rows if r.get('status') == 'ok']
    feasible = sum(int(float(r['feasible'])) for r in ok)
    out = {'samples': n, 'failed_points': n - len(ok), 'feasible': feasible,
           'probability_feasible': feasible / n if n else float('nan'),
           'probability_feasible_ci95': list(wilson_interval(feasible, n)),
           'quantiles': {}}
    for key in ('rms_hip_deg', 'rms_knee_deg', 'max_hip_deg', 'max_knee_deg',
                'mean_excitation'):
        values = np.array([float(r[key]) for r in ok])
        out['quantiles'][key] = ({f'q{int(q * 100):02d}': float(np.quantile(values, q))
                                  for q in QUANTILES} if values.size else {})
    muscles = [r['limiting_muscle'] for r in ok if not int(float(r['feasible']))]
    out['limiting_muscles'] = {m: muscles.count(m) for m in sorted(set(muscles))}
    return out


# ---------------------------------------------------------------------------------------------
# The results table (CSV, one row per evaluated point, written as the rows arrive)
# ---------------------------------------------------------------------------------------------

RESULTS_FILE = 'results.csv'
# Last column of every complete row: a row cut by a crash lacks it and is ignored.
END_COLUMN = 'end'


def point_labels(study):
    """Point columns of the study: the axis labels, and the Monte Carlo sample and keys."""
    labels = study.labels()
    if study.monte_carlo is not None:
        labels += ['sample'] + [k for k in study.monte_carlo.parameters if k not in labels]
    return labels


def result_columns(study):
    """Every column of the study's results table, in order."""
    return ['point_id', 'kind'] + point_labels(study) + list(METRIC_NAMES) + [END_COLUMN]


class ResultsTable:
    """Append-only CSV of a study's rows; each row is flushed to disk as it is written.

    The header must equal the study's columns (a table of another study is refused). A row
    left incomplete by a crash is ended with a newline before the next is appended, and is
    ignored by :func:`read_results`.
    """

    def __init__(self, path, columns):
        self.path = Path(path)
        self.columns = list(columns)
        exists = self.path.is_file() and self.path.stat().st_size > 0
        if exists:
            with open(self.path, newline='', encoding='utf-8') as handle:
                header = next(csv.reader(handle), [])
            if header != self.columns:
                raise StudyError(f'{self.path} holds the results of a study with other columns '
                                 f'({len(header)} columns); write this study to another --out')
            with open(self.path, 'rb') as handle:
                handle.seek(-1, os.SEEK_END)
                ends_with_newline = handle.read(1) == b'\n'
        self._file = open(self.path, 'a', newline='', encoding='utf-8')
        if exists and not ends_with_newline:
            self._file.write('\r\n')
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction='ignore')
        if not exists:
            self._writer.writeheader()
        self._sync()
        self.written = 0

    def _sync(self):
        self._file.flush()
        os.fsync(self._file.fileno())

    def append(self, row):
        """Write one row (missing columns empty) and push it to disk."""
        self._writer.writerow({**{k: _cell(v) for k, v in row.items()}, END_COLUMN: 1})
        self._sync()
        self.written += 1

    def close(self):
        """Close the file."""
        self._file.close()

    def __enter__(self):
        """Use as a context manager."""
        return self

    def __exit__(self, *exc):
        """Close on leaving the context."""
        self.close()


def _cell(value):
    if isinstance(value, float):
        return repr(value)
    return value


def read_results(path):
    """Rows of a results table by point id (the last complete row of a point wins)."""
    path = Path(path)
    rows = {}
    if not path.is_file():
        return rows
    with open(path, newline='', encoding='utf-8') as handle:
        for row in csv.DictReader(handle):
            if row.get(END_COLUMN) == '1' and row.get('point_id'):
                rows[row['point_id']] = row
    return rows


def row_feasible(row, criterion='verdict'):
    """Return a row's verdict (or, ``tracking``, its tracking within the bounds); None: failed."""
    if row.get('status') != 'ok':
        return None
    key = 'feasible' if criterion == 'verdict' else 'tracking_within_bounds'
    return bool(int(float(row[key])))
