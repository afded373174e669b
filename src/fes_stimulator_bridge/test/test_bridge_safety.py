"""Safety layer: rejection (never clamping), rate limits, dead-man, e-stop; hostile streams."""

import math

from fes_model.profile import RecruitmentCalibration
from fes_msgs.msg import StimulatorStatus as S  # noqa: N814
from hypothesis import example, given, settings, strategies as st
import pytest

from fes_stimulator_bridge import core, safety
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge.transport import Transport

CAL = RecruitmentCalibration(modulation='pulse_width', threshold_us=60.0, saturation_us=350.0,
                             current_ma=60.0, threshold_ma=15.0, saturation_ma=80.0,
                             pulse_width_us=300.0, frequency_hz=33.0)
MAX_PW = (400.0, 360.0, 400.0, 380.0)
MAX_CUR = (70.0, 65.0, 70.0, 61.0)
PW_RATE = 5000.0
CUR_RATE = 2000.0


class WireTransport(Transport):
    """Encodes every update into a real ScienceMode2 frame and keeps the decoded pulses."""

    name = 'wire'

    def __init__(self):
        self.frames = []
        self.stops = 0
        self.opened = False

    def open(self, config):
        self.opened = True

    def update(self, pulses):
        frame = sm2.start_channel_list_mode(len(self.frames) & 0xFF, list(pulses))
        self.frames.append(sm2.parse_start_data(sm2.decode(frame).data))

    def stop(self):
        self.stops += 1
        self.frames.append(None)

    def close(self):
        self.opened = False

    def fault(self):
        return None


def make_core(clock=None, channel_numbers=(1, 2, 3, 4)):
    limits = safety.SafetyLimits(MAX_PW, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4, 0.04)
    cfg = core.BridgeConfig(limits, (CAL,) * 4, channel_numbers=channel_numbers,
                            frequency_hz=33.0)
    wire = WireTransport()
    bc = core.BridgeCore(cfg, lambda: wire, clock=clock or (lambda: 0.0))
    bc.configure()
    bc.activate()
    return bc, wire


def test_zero_excitation_is_no_pulse_on_the_wire():
    bc, wire = make_core()
    delivered, reason = bc.handle_excitation([0.0, 0.0, 0.0, 0.0], now_s=0.0)
    assert reason is None
    assert wire.frames[-1] == [(0, 0, 0)] * 4
    assert delivered.pulse_width_us == [0] * 4


def test_mapping_is_the_recruitment_inverse_after_ramp():
    bc, wire = make_core()
    for k in range(20):       # ramp (100 us / 20 ms) reaches the target within 20 steps
        bc.handle_excitation([0.5, 0.0, 0.0, 0.0], now_s=0.02 * k)
    # u = 0.5 -> 60 + 0.5 * (350 - 60) = 205 us at 60 mA
    assert wire.frames[-1][0] == (0, 205, 60)


def test_delivered_says_when_the_limits_changed_the_command():
    # The controller accounts what its command became only when it was limited (the bridge
    # node repeats such a Delivered on /fes/stimulation/limited).
    bc, wire = make_core()
    delivered, _ = bc.handle_excitation([0.5, 0.0, 0.0, 0.0], now_s=0.0)
    assert delivered.limited, 'an onset to 205 us is one rate step (100 us)'
    assert delivered.pulse_width_us[0] == 100
    for k in range(1, 20):
        delivered, _ = bc.handle_excitation([0.5, 0.0, 0.0, 0.0], now_s=0.02 * k)
    assert delivered.pulse_width_us[0] == 205 and not delivered.limited
    # Rounding to whole us and mA is not a limit (u = 0.3 maps to 147 us).
    delivered, _ = bc.handle_excitation([0.3, 0.0, 0.0, 0.0], now_s=0.42)
    assert delivered.pulse_width_us[0] == 147 and not delivered.limited
    # A decrease is immediate, and zero is what was asked.
    delivered, _ = bc.handle_excitation([0.0, 0.0, 0.0, 0.0], now_s=0.44)
    assert delivered.pulse_width_us == [0] * 4 and not delivered.limited


@pytest.mark.parametrize('bad,word', [
    ([math.nan, 0, 0, 0], 'not finite'), ([math.inf, 0, 0, 0], 'not finite'),
    ([1.5, 0, 0, 0], 'outside'), ([-0.1, 0, 0, 0], 'outside'), ([0.1, 0.1, 0.1], 'exactly 4'),
    ([0.1] * 5, 'exactly 4'), (['x', 0, 0, 0], 'not a sequence')])
def test_bad_excitation_rejected_with_reason_and_nothing_sent(bad, word):
    bc, wire = make_core()
    bc.handle_excitation([0.2] * 4, now_s=0.0)
    n = len(wire.frames)
    delivered, reason = bc.handle_excitation(bad, now_s=0.01)
    assert delivered is None and word in reason
    assert len(wire.frames) == n
    st_ = bc.status()
    assert st_.fault == safety.FAULT_COMMAND_REJECTED and word in st_.fault_reason
    assert st_.commands_rejected == 1


def test_out_of_range_stimulation_rejected_not_clamped():
    gate = safety.SafetyGate(safety.SafetyLimits(MAX_PW, MAX_CUR, [1e9] * 4, [1e9] * 4))
    pulses, reason = gate.process([361.0, 0, 0, 0], [60.0, 0, 0, 0], 0.0)
    assert pulses is not None       # 361 us is within channel 0's 400 us
    pulses, reason = gate.process([0, 361.0, 0, 0], [0, 60.0, 0, 0], 0.1)
    assert pulses is None and 'exceeds its limit 360.0 us' in reason
    pulses, reason = gate.process([0, 0, 0, 100.0], [0, 0, 0, 61.5], 0.2)
    assert pulses is None and 'current 61.5 mA' in reason
    pulses, reason = gate.process([0, 0, 0], [0, 0, 0], 0.3)
    assert pulses is None and 'exactly 4' in reason


def test_increase_rate_limited_decrease_immediate():
    bc, wire = make_core()
    bc.handle_excitation([1.0, 0, 0, 0], now_s=0.0)    # onset: rate x one 20 ms period
    first = wire.frames[-1][0][1]
    assert first == int(PW_RATE * 0.02) == 100
    bc.handle_excitation([1.0, 0, 0, 0], now_s=0.02)
    assert wire.frames[-1][0][1] == first + int(PW_RATE * 0.02)
    bc.handle_excitation([1.0, 0, 0, 0], now_s=0.09)   # a late update: still one period
    assert wire.frames[-1][0][1] == first + 2 * int(PW_RATE * 0.02)
    bc.handle_excitation([0.0, 0, 0, 0], now_s=0.10)   # decrease: at once
    assert wire.frames[-1][0] == (0, 0, 0)


def test_carried_fraction_never_rounds_into_one_unit_more():
    # Found by the hostile-stream test: 0.03145 - 0.03125 s credits 0.99999999999999 us, the
    # pulse stays at 60 us with the fraction carried, and 60.99999999999999 + 100 is 161.0 in
    # floating point: a 101 us rise in one 20 ms update against the 100 us limit.
    limiter = safety.RateLimiter((PW_RATE,) * 4, (CUR_RATE,) * 4, period_s=0.02)
    assert limiter.apply([60.0] * 4, [60.0] * 4, 0.03125)[0] == (60, 40)
    assert limiter.apply([350.0] * 4, [60.0] * 4, 0.03145)[0] == (60, 40)
    assert limiter.pulse_width_us[0] > 60.9999      # the fraction is carried
    pw, cur = limiter.apply([350.0] * 4, [60.0] * 4, 1.03145)[0]
    assert pw == 60 + 100 and cur == 60     # the current reaches its 60 mA target
    # A slow ramp at a high update rate still moves through the carried fraction.
    limiter = safety.RateLimiter((PW_RATE,) * 4, (CUR_RATE,) * 4, period_s=0.02)
    limiter.apply([100.0] * 4, [60.0] * 4, 0.0)
    sent = [limiter.apply([350.0] * 4, [60.0] * 4, 1e-4 * k)[0][0] for k in range(1, 11)]
    assert sent[-1] == 100 + 5 and all(b - a <= 1 for a, b in zip([100] + sent, sent))


@pytest.mark.parametrize('restart', ['activation', 'deadman', 'estop_reset', 'reset'])
def test_onset_after_every_stop_is_one_rate_step(restart):
    """From zero the first pulse is at most rate x period: after activation and after stops."""
    now = [0.0]
    bc, wire = make_core(clock=lambda: now[0])
    if restart != 'activation':
        for k in range(10):
            bc.handle_excitation([1.0] * 4, now_s=0.02 * k)
        assert wire.frames[-1][0][1] == 350
        t = 0.2
        if restart == 'deadman':
            assert bc.tick(t + 0.05) is not None       # 0.04 s dead-man: zero sent
            t += 0.1
        elif restart == 'estop_reset':
            bc.emergency_stop('test')
            assert bc.reset()[0]
        else:
            assert bc.reset()[0]
        assert wire.frames[-1] in (None, [(0, 0, 0)] * 4)
        now[0] = t
    else:
        t = 0.0
    bc.handle_excitation([1.0] * 4, now_s=t)
    assert [pw for _, pw, _ in wire.frames[-1]] == [100] * 4


def test_rate_limit_follows_the_delivered_value_not_the_request():
    """While a pulse is quantised to zero the limiter does not climb beyond one device step."""
    gate = safety.SafetyGate(safety.SafetyLimits(MAX_PW, MAX_CUR, [PW_RATE] * 4, [PW_RATE] * 4))
    # A current below 1 mA is sent as no pulse: 0 us delivered for ten 20 ms updates.
    for k in range(10):
        pulses, _ = gate.process([300.0, 0, 0, 0], [0.5, 0, 0, 0], 0.02 * k)
        assert pulses[0] == (0, 0)
    pulses, _ = gate.process([300.0, 0, 0, 0], [60.0, 0, 0, 0], 0.2)
    assert pulses[0] == (100, 60)            # one step (100 us) from what was delivered (0)
    # A slow ramp whose step is below the device's smallest increase still moves at its rate,
    # and a single update never rises by more than the smallest increase (20 us from no pulse,
    # then 1 us).
    slow = safety.SafetyGate(safety.SafetyLimits(MAX_PW, MAX_CUR, [500.0] * 4, [1e6] * 4))
    delivered = []
    for k in range(200):                     # 1 kHz updates at 500 us/s: 0.5 us each
        pulses, _ = slow.process([300.0, 0, 0, 0], [60.0, 0, 0, 0], 0.001 * k)
        delivered.append(pulses[0][0])
    steps = [b - a for a, b in zip(delivered, delivered[1:])]
    assert max(steps) == sm2.MIN_DEVICE_PULSE_WIDTH_US and steps.count(20) == 1
    assert max(steps[steps.index(20) + 1:]) == 1
    credited_us = 500.0 * (0.02 + 0.199)     # the onset's period, then 199 x 1 ms
    assert credited_us - 1 <= delivered[-1] <= credited_us


@pytest.mark.parametrize('modes,freq,ok', [((0, 0, 0, 0), 33.0, True),
                                           ((2, 0, 0, 0), 41.0, False),
                                           ((0, 0, 0, 0), 50.0, False)])
def test_charge_per_second_is_checked_at_configure(modes, freq, ok):
    """The shipped able_bodied limits: 28 uC per pulse, 1000 uC/s; calibration 350 us, 60 mA."""
    limits = safety.SafetyLimits(MAX_PW, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4, 0.1, 0.02,
                                 [28.0] * 4, [1000.0] * 4)
    cal = RecruitmentCalibration(modulation='pulse_width', threshold_us=60.0,
                                 saturation_us=350.0, current_ma=60.0, threshold_ma=15.0,
                                 saturation_ma=80.0, pulse_width_us=300.0, frequency_hz=33.0)
    make = lambda: core.BridgeConfig(limits, (cal,) * 4, pulse_modes=modes,  # noqa: E731
                                     frequency_hz=freq, inter_pulse_interval_s=0.008)
    if ok:
        assert make().pulses_per_s == (33.0,) * 4
    else:
        with pytest.raises(core.ConfigurationError, match='uC/s, beyond max_charge_per_s_uc'):
            make()
    tight = safety.SafetyLimits(MAX_PW, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4, 0.1, 0.02,
                                [20.0] * 4, [1e6] * 4)
    with pytest.raises(core.ConfigurationError, match='21.00 uC per pulse, beyond'):
        core.BridgeConfig(tight, (cal,) * 4, frequency_hz=33.0)


def test_charge_is_checked_on_every_update():
    """A request within the pulse width and current limits but beyond a charge limit is refused."""
    limits = safety.SafetyLimits(MAX_PW, MAX_CUR, [1e9] * 4, [1e9] * 4, 0.1, 0.02,
                                 [20.0] * 4, [600.0] * 4)
    gate = safety.SafetyGate(limits, pulses_per_s=(33.0, 33.0, 99.0, 33.0))
    pulses, reason = gate.process([400.0, 0, 0, 0], [60.0, 0, 0, 0], 0.0)     # 24 uC
    assert pulses is None and 'charge 24.00 uC per pulse on channel index 0' in reason
    pulses, reason = gate.process([0, 0, 300.0, 0], [0, 0, 21.0, 0], 0.1)     # 6.3 uC x 99/s
    assert pulses is None and 'charge 624 uC/s on channel index 2' in reason
    pulses, reason = gate.process([0, 0, 0, 300.0], [0, 0, 0, 21.0], 0.2)     # 6.3 uC x 33/s
    assert reason is None and pulses[3] == (300, 21)


def test_deadman_zeroes_output_after_timeout():
    now = [0.0]
    bc, wire = make_core(clock=lambda: now[0])
    bc.handle_excitation([0.8] * 4, now_s=0.0)
    assert bc.tick(0.039) is None
    n = len(wire.frames)
    delivered = bc.tick(0.0401)
    assert delivered is not None and delivered.pulse_width_us == [0] * 4
    assert wire.frames[n] == [(0, 0, 0)] * 4
    st_ = bc.status()
    assert st_.fault == safety.FAULT_DEADMAN_TIMEOUT and 'dead-man' in st_.fault_reason
    assert bc.tick(0.2) is None                       # trips once
    bc.handle_excitation([0.8] * 4, now_s=0.3)         # resumes, ramping from zero
    assert bc.status().fault == safety.FAULT_NONE
    assert wire.frames[-1][0][1] <= PW_RATE * 0.04


def test_emergency_stop_latches_until_reset():
    bc, wire = make_core()
    bc.handle_excitation([0.5] * 4, now_s=0.0)
    bc.emergency_stop('test')
    assert wire.frames[-1] is None and wire.stops == 1   # stop sent at once
    n = len(wire.frames)
    for k in range(5):
        delivered, reason = bc.handle_excitation([0.5] * 4, now_s=0.01 * k)
        assert delivered is None and 'emergency stop latched' in reason
    assert len(wire.frames) == n
    assert bc.status().state == core.STATE_EMERGENCY_STOP
    ok, _ = bc.reset()
    assert ok and bc.status().state == core.STATE_ACTIVE
    assert bc.handle_excitation([0.5] * 4, now_s=1.0)[0] is not None


def test_configuration_errors_name_the_problem():
    limits = safety.SafetyLimits([300.0] * 4, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4)
    with pytest.raises(core.ConfigurationError, match='full excitation needs 350 us'):
        core.BridgeConfig(limits, (CAL,) * 4)
    ok = safety.SafetyLimits(MAX_PW, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4)
    with pytest.raises(core.ConfigurationError, match='distinct'):
        core.BridgeConfig(ok, (CAL,) * 4, channel_numbers=(1, 1, 2, 3))
    with pytest.raises(core.ConfigurationError, match='shorter'):
        core.BridgeConfig(ok, (CAL,) * 4, pulse_modes=(2, 0, 0, 0), frequency_hz=50.0)
    with pytest.raises(ValueError, match='device range'):
        safety.SafetyLimits([501.0] * 4, MAX_CUR, [PW_RATE] * 4, [CUR_RATE] * 4)


def test_constants_match_the_status_message():
    assert (safety.FAULT_NONE, safety.FAULT_COMMAND_REJECTED, safety.FAULT_DEADMAN_TIMEOUT,
            safety.FAULT_NO_ACK, safety.FAULT_NEGATIVE_ACK, safety.FAULT_ELECTRODE_ERROR,
            safety.FAULT_DEVICE_EMERGENCY_STOP, safety.FAULT_DEVICE_LOST,
            safety.FAULT_GARBAGE_RESPONSE, safety.FAULT_TRANSPORT_ERROR) == (
        S.FAULT_NONE, S.FAULT_COMMAND_REJECTED, S.FAULT_DEADMAN_TIMEOUT, S.FAULT_NO_ACK,
        S.FAULT_NEGATIVE_ACK, S.FAULT_ELECTRODE_ERROR, S.FAULT_DEVICE_EMERGENCY_STOP,
        S.FAULT_DEVICE_LOST, S.FAULT_GARBAGE_RESPONSE, S.FAULT_TRANSPORT_ERROR)
    assert (core.STATE_UNCONFIGURED, core.STATE_INACTIVE, core.STATE_ACTIVE, core.STATE_FAULT,
            core.STATE_EMERGENCY_STOP) == (S.STATE_UNCONFIGURED, S.STATE_INACTIVE,
                                           S.STATE_ACTIVE, S.STATE_FAULT,
                                           S.STATE_EMERGENCY_STOP)


hostile_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(0.0, 1.0), st.just(1.0), st.just(0.0),
                          st.integers(-10**12, 10**12))
hostile_command = st.one_of(st.lists(hostile_value, min_size=4, max_size=4),
                            st.lists(hostile_value, min_size=0, max_size=9),
                            st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
step = st.tuples(hostile_command, st.one_of(st.just(0.0), st.floats(0.0, 0.1),
                                            st.floats(0.0, 5.0)), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.lists(step, min_size=1, max_size=60))
@example(stream=[([], 0.0, False), ([1e-300, 1.0, 0.0, 0.0], 0.03125, False),
                 ([1.0, 0.0, 0.0, 0.0], 0.0002, False), ([0.0, 0.0, 2.0, 1.0], 1.0, False),
                 ([1.0, 0.0, 0.0, 0.0], 0.0, False)])
def test_no_frame_beyond_limits_under_hostile_streams(stream):
    bc, wire = make_core(channel_numbers=(4, 2, 3, 1))
    order = sorted(range(4), key=lambda i: bc.config.channel_numbers[i])
    t = 0.0
    last = [(0, 0)] * 4
    t_last = None           # time of the last rate-limited update (the limiter's dt origin)
    for command, dt, tick in stream:
        t += dt
        n = len(wire.frames)
        delivered, reason = bc.handle_excitation(command, now_s=t)
        if safety.check_excitation(command) is not None:
            assert delivered is None and reason and len(wire.frames) == n
        allowance = PW_RATE * (0.02 if t_last is None else min(t - t_last, 0.02))
        if len(wire.frames) > n:
            t_last = t
        if tick:
            bc.tick(t)
        for frame in wire.frames[n:]:
            if frame is None or frame == [(0, 0, 0)] * 4:
                last = [(0, 0)] * 4
                t_last = None if frame is None or frame is not wire.frames[n] else t_last
                continue
            assert len(frame) == 4
            for slot, (mode, pw, cur) in enumerate(frame):
                i = order[slot]
                assert pw <= MAX_PW[i] and cur <= MAX_CUR[i]
                assert pw == 0 or pw >= sm2.MIN_DEVICE_PULSE_WIDTH_US
                assert (pw == 0) == (cur == 0)
                if last[i][0] == 0:     # an onset: one step, or the shortest pulse
                    assert pw <= max(allowance, sm2.MIN_DEVICE_PULSE_WIDTH_US)
                else:
                    assert pw - last[i][0] <= math.ceil(allowance)
                last[i] = (pw, cur)
        if bc.gate.deadman_tripped:
            t_last = None
