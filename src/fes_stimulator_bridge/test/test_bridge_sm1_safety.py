"""No ScienceMode1 frame on the wire ever exceeds the safety limits (hostile command streams)."""

from fes_model.profile import RecruitmentCalibration
from hypothesis import given, HealthCheck, settings, strategies as st

from fes_stimulator_bridge import core, safety
from fes_stimulator_bridge import sciencemode1 as sm1
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge import transport_sm1 as tp1

CFG = sm2.ChannelListConfig((1, 2, 3, 4), sm2.main_time_code(0.03), sm2.inter_pulse_code(0.008))

hostile_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(0.0, 600.0), st.just(126.5), st.just(127.0),
                          st.just(130.0), st.just(0.0), st.integers(-10**12, 10**12))
hostile_channels = st.one_of(st.lists(hostile_value, min_size=4, max_size=4),
                             st.lists(hostile_value, min_size=0, max_size=9),
                             st.lists(st.floats(0.0, 500.0), min_size=4, max_size=4))
# (pulse widths, currents, time step): time steps of 0 are bursts.
step = st.tuples(hostile_channels, hostile_channels,
                 st.one_of(st.just(0.0), st.floats(0.0, 0.05), st.floats(0.0, 2.0)))
limits_strategy = st.builds(
    safety.SafetyLimits,
    st.lists(st.floats(0.0, 500.0), min_size=4, max_size=4),
    st.lists(st.floats(0.0, 130.0), min_size=4, max_size=4),    # 127-130 mA: above the RehaStim
    st.lists(st.one_of(st.floats(1.0, 1e5), st.just(1e9)), min_size=4, max_size=4),
    st.lists(st.one_of(st.floats(1.0, 1e5), st.just(1e9)), min_size=4, max_size=4),
    st.floats(0.005, 1.0))


def _near(limit):
    """Values at, just below and just above a limit (where an off-by-one would show)."""
    return st.sampled_from([limit, limit + 1e-9, limit + 0.5, limit + 1.0, limit - 0.5,
                            float(int(limit)), float(int(limit)) + 1.0])


def _step_near(limits):
    pws = st.tuples(*[_near(v) for v in limits.max_pulse_width_us]).map(list)
    curs = st.tuples(*[_near(v) for v in limits.max_current_ma]).map(list)
    return st.tuples(st.one_of(pws, hostile_channels), st.one_of(curs, hostile_channels),
                     st.one_of(st.just(0.0), st.floats(0.0, 0.05), st.floats(0.0, 2.0)))


def _wire_updates(transport):
    """Every update frame the transport wrote, decoded by an independent parser."""
    parser = sm1.FrameParser(active_channels=4)
    updates = []
    for command, raw, problem in parser.feed(b''.join(transport.sent)):
        assert command is not None, (raw.hex(), problem)      # nothing malformed is ever sent
        if command.ident == sm1.IDENT_UPDATE:
            updates.append(command.pulses)
        assert command.ident != sm1.IDENT_SINGLE_PULSE
    return updates


def _assert_within(updates, limits, order=(0, 1, 2, 3)):
    for pulses in updates:
        assert len(pulses) == 4
        for slot, (mode, pw, cur) in enumerate(pulses):
            i = order[slot]
            assert pw <= limits.max_pulse_width_us[i] and cur <= limits.max_current_ma[i]
            assert pw <= sm1.MAX_PULSE_WIDTH_US and cur <= sm1.MAX_CURRENT_MA
            assert pw == 0 or pw >= sm1.MIN_DEVICE_PULSE_WIDTH_US
            assert mode == sm1.PULSE_SINGLE


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(limits_strategy, st.data())
def test_gate_then_sciencemode1_frames_never_exceed_the_limits(limits, data):
    stream = data.draw(st.lists(st.one_of(step, _step_near(limits)), min_size=1, max_size=40))
    gate = safety.SafetyGate(limits)
    transport = tp1.make_mock_sciencemode1_transport()
    transport.open(CFG)
    try:
        t = 0.0
        for pws, curs, dt in stream:
            t += dt
            if gate.deadman_expired(t):
                transport.update([(0, 0, 0)] * 4)
            pulses, reason = gate.process(pws, curs, t)
            if pulses is None:
                assert reason
                continue
            try:
                transport.update([(0, pw, cur) for pw, cur in pulses])
            except ValueError:
                # The codec refused (a gate limit above the RehaStim's 126 mA): the bridge core
                # treats this as a fault and stops; nothing was written.
                assert any(cur > sm1.MAX_CURRENT_MA for _, cur in pulses)
                transport.stop()
        assert transport.fault() is None
        _assert_within(_wire_updates(transport), limits)
        assert transport.link.device.errors == []    # the device never had to refuse a frame
    finally:
        transport.close()


CAL = RecruitmentCalibration('pulse_width', 60.0, 350.0, 60.0, 15.0, 80.0, 300.0, 33.0)
excitation_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                             st.floats(0.0, 1.0), st.just(1.0), st.just(0.0),
                             st.integers(-10**6, 10**6))
excitation = st.one_of(st.lists(excitation_value, min_size=4, max_size=4),
                       st.lists(excitation_value, min_size=0, max_size=9),
                       st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(excitation, st.floats(0.0, 0.1), st.booleans()), min_size=1,
                max_size=40),
       st.permutations([1, 2, 3, 4]))
def test_bridge_core_over_sciencemode1_under_hostile_excitations(stream, channels):
    limits = safety.SafetyLimits((400.0, 360.0, 400.0, 380.0), (70.0, 65.0, 70.0, 61.0),
                                 [5000.0] * 4, [2000.0] * 4, 0.04)
    config = core.BridgeConfig(limits, (CAL,) * 4, channel_numbers=tuple(channels),
                               frequency_hz=33.0)
    made = []

    def factory():
        made.append(tp1.make_mock_sciencemode1_transport())
        return made[-1]

    bc = core.BridgeCore(config, factory)
    bc.configure()
    bc.activate()
    order = sorted(range(4), key=lambda i: channels[i])
    try:
        t = 0.0
        for command, dt, tick in stream:
            t += dt
            delivered, reason = bc.handle_excitation(command, now_s=t)
            if safety.check_excitation(command) is not None:
                assert delivered is None and reason
            if tick:
                bc.tick(t)
        assert bc.status().state == core.STATE_ACTIVE
    finally:
        bc.cleanup()
    transport = made[-1]
    _assert_within(_wire_updates(transport), limits, order)
    assert transport.sent[-1] == sm1.STOP_FRAME          # cleanup stopped the device
    assert not transport.link.device.running


def test_gate_limit_above_the_rehastim_maximum_faults_and_stops():
    # SafetyLimits allow up to 130 mA (RehaStim2); the RehaStim stops at 126 mA. A command of
    # 128 mA within such a limit is refused by the codec, and the core stops stimulation.
    limits = safety.SafetyLimits([500.0] * 4, [130.0] * 4, [1e9] * 4, [1e9] * 4, 1.0)
    cal = RecruitmentCalibration('current', 10.0, 130.0, 60.0, 20.0, 128.0, 300.0, 33.0)
    config = core.BridgeConfig(limits, (cal,) * 4, frequency_hz=33.0)
    bc = core.BridgeCore(config, tp1.make_mock_sciencemode1_transport)
    bc.configure()
    bc.activate()
    try:
        delivered, reason = bc.handle_excitation([0.5] * 4, now_s=0.0)
        assert reason is None
        delivered, reason = bc.handle_excitation([1.0] * 4, now_s=0.5)
        assert delivered.current_ma == [0] * 4 and '126 mA' in reason
        assert bc.status().state == core.STATE_FAULT
        assert bc.status().fault == safety.FAULT_TRANSPORT_ERROR
        device = bc.transport.link.device
        assert not device.running
        assert all(cur <= sm1.MAX_CURRENT_MA for _, c in device.received for _, _, cur in
                   c.pulses)
    finally:
        bc.cleanup()
