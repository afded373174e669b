"""The gait reference: a gait bag as a :class:`fes_model.gait.GaitTrajectory`, and its windows.

The gait reference is what the gait player (:mod:`fes_model.gait_player`) sends on
``/fes/gait_reference`` and what plant and controller read back (:mod:`fes_model.preview`): the
current sample and the preview window that follows it. This module is its pure core (no
rclpy): :func:`load_reference_gait` reads a gait bag (messages decoded with the schema stored
in the bag, so no message package has to be installed; the default bag is the shipped
``bags/reference_gait``, :func:`fes_bags.reference_gait.default_gait_bag`), and
:func:`preview_window` samples a trajectory into the fields of one message.
"""

from pathlib import Path

from fes_bags.bag_io import BagError, BagReader, decode_messages
from fes_bags.reference_gait import default_gait_bag
from fes_common import topics
import numpy as np

from fes_model.gait import EVENT_HEEL_STRIKE, GaitTrajectory


def load_reference_gait(path=None, topic=topics.GAIT_REFERENCE):
    """Load a gait bag (fes_msgs/GaitReference messages) as a GaitTrajectory.

    Each message's ``sample[0]`` is the current sample; preview samples are ignored. Times
    are the header stamps relative to the first one. ``trunk_velocity_rad_s`` (not in the
    message) is ``numpy.gradient`` of the trunk angle, the same formula ``gait_convert`` uses.

    Parameters
    ----------
    path : path, optional
        Bag directory; default: the shipped reference gait (:func:`default_gait_bag`).
    topic : str
        Topic holding the gait reference.

    Returns
    -------
    fes_model.gait.GaitTrajectory
        Angles in rad (hip = thigh relative to trunk, knee flexion, trunk lean forward, all
        positive), GRF on the leg in N, CoP relative to the hip in m, hip acceleration in
        m/s^2 (world x forward, y up), events bit flags (1 heel strike, 2 toe off).

    Raises
    ------
    BagError
        If the bag is unreadable, lacks the topic or holds messages without samples.
    """
    bag = Path(path) if path is not None else default_gait_bag()
    fields = ('hip_angle_rad', 'hip_velocity_rad_s', 'knee_angle_rad', 'knee_velocity_rad_s',
              'trunk_angle_rad', 'hip_acceleration_x_m_s2', 'hip_acceleration_y_m_s2',
              'grf_x_n', 'grf_y_n', 'cop_x_m', 'cop_y_m')
    columns = {name: [] for name in fields + ('in_stance', 'events')}
    stamps = []
    reader = BagReader(bag)
    reader.check_topics([topic])
    for raw, msg in decode_messages(bag, topics=[topic]):
        if not msg.sample:
            raise BagError(f'{bag}: a {topic} message at {raw.log_time_ns} ns has no sample; '
                           'the gait bag must hold sample[0] (the current sample)')
        current = msg.sample[0]
        stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        for name in fields:
            columns[name].append(float(getattr(current, name)))
        columns['in_stance'].append(bool(current.in_stance))
        columns['events'].append(int(current.events))
    if len(stamps) < 2:
        raise BagError(f'{bag}: topic {topic} holds {len(stamps)} message(s); a gait needs >= 2')
    stamps = np.asarray(stamps, dtype=np.int64)
    time_s = (stamps - stamps[0]) * 1e-9
    arrays = {name: np.asarray(values, dtype=float) for name, values in columns.items()
              if name not in ('in_stance', 'events')}
    metadata = {'bag': str(bag), 'topic': topic, 'start_stamp_ns': int(stamps[0])}
    if reader.metadata is not None:
        metadata.update(reader.metadata.get('custom_data') or {})
    try:
        return GaitTrajectory(
            time_s=time_s,
            trunk_velocity_rad_s=np.gradient(arrays['trunk_angle_rad'], time_s),
            in_stance=np.asarray(columns['in_stance'], dtype=bool),
            events=np.asarray(columns['events'], dtype=np.uint8),
            source=str(bag), metadata=metadata, **arrays)
    except ValueError as err:
        raise BagError(f'{bag}: {err}') from err


# Fields of one fes_msgs/GaitSample, in message order.
PREVIEW_FIELDS = ('time_from_stamp_s', 'hip_angle_rad', 'hip_velocity_rad_s', 'knee_angle_rad',
                  'knee_velocity_rad_s', 'trunk_angle_rad', 'hip_acceleration_x_m_s2',
                  'hip_acceleration_y_m_s2', 'in_stance', 'grf_x_n', 'grf_y_n', 'cop_x_m',
                  'cop_y_m', 'events')


def cycle_window(traj):
    """Return (start, period) in s of the whole gait cycles (first to last heel strike).

    Returns (first time, duration) when the trajectory has fewer than two heel strikes.
    """
    strikes = traj.time_s[(np.asarray(traj.events) & EVENT_HEEL_STRIKE) > 0]
    if len(strikes) >= 2:
        return float(strikes[0]), float(strikes[-1] - strikes[0])
    return float(traj.time_s[0]), traj.duration_s


def cycle_samples(traj):
    """Return the sample indices of the lead-in and of the whole cycles (:func:`cycle_window`).

    The lead-in is before the first heel strike, played once; the cycles run from the first
    heel strike up to (not including) the last, the span a repetition repeats.
    """
    start, period = cycle_window(traj)
    t = traj.time_s
    return (np.flatnonzero(t < start - 1e-9),
            np.flatnonzero((t >= start - 1e-9) & (t < start + period - 1e-9)))


def preview_window(traj, t_s, horizon_s, step_s, periodic=False) -> dict:
    """Sample the gait at ``t_s`` and over the preview window that follows.

    Sample k is at ``t_s + k * step_s`` for k = 0 .. round(horizon_s / step_s), so the window
    holds ``1 + round(horizon_s / step_s)`` samples (31 for 0.6 s at 0.02 s). Continuous values
    are interpolated linearly; ``in_stance`` is taken from the nearest earlier sample;
    ``events`` of sample k >= 1 collects (bitwise or) every event in ``(t_{k-1}, t_k]`` so no
    heel strike or toe off is lost when the step is coarser than the recording. Beyond the end
    the last sample is held, unless ``periodic``: then time beyond the last heel strike wraps
    to the first (:func:`cycle_window`), as a looping player plays it: the samples before the
    first heel strike are its lead-in, played once, the whole cycles after it repeat.

    Returns
    -------
    dict
        Arrays keyed by :data:`PREVIEW_FIELDS`; ``time_from_stamp_s`` = k * step_s.
    """
    if step_s <= 0 or horizon_s < 0:
        raise ValueError(f'preview step {step_s} s must be > 0 and horizon {horizon_s} s >= 0')
    n = int(round(horizon_s / step_s))
    offsets = step_s * np.arange(n + 1)
    times = float(t_s) + offsets
    if periodic:
        start, period = cycle_window(traj)
        times = np.where(times >= start + period - 1e-9,
                         start + np.mod(times - start, period), times)
    values = traj.sample(times)
    out = {'time_from_stamp_s': offsets}
    for name in PREVIEW_FIELDS[1:]:
        out[name] = np.asarray(values[name])
    events = np.asarray(traj.events, dtype=np.uint8)
    idx = np.searchsorted(traj.time_s, times + 1e-9, side='right') - 1
    collected = np.zeros(len(times), dtype=np.uint8)
    for k in range(len(times)):
        if k == 0 or idx[k] < idx[k - 1]:
            lo = max(idx[k], 0)
        else:
            lo = idx[k - 1] + 1
        hi = idx[k]
        if hi >= lo >= 0:
            collected[k] = np.bitwise_or.reduce(events[lo:hi + 1])
    out['events'] = collected
    return out
