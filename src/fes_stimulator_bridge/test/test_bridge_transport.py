"""Transports: mock device and ScienceMode2 over the emulator's pty, with injected faults.

The tests taking ``serial_protocol`` (conftest.py) run for ScienceMode2 and ScienceMode1.
"""

import os
import subprocess
import sys
import time

from fes_common.realtime import _realtime_permitted, LOOP_RT_PRIORITY_ENV
from fes_common.testing import child_env
from fes_model.profile import RecruitmentCalibration
import pytest

from fes_stimulator_bridge import core, safety
from fes_stimulator_bridge import sciencemode2 as sm2
from fes_stimulator_bridge import transport as tp
from fes_stimulator_bridge import transport_sm1 as tp1
from fes_stimulator_bridge import sciencemode1 as sm1
from fes_stimulator_bridge.device import ReceivedHistory, RehaStim2Device
from fes_stimulator_bridge.emulator_sm1 import RehaStimDevice

CFG = sm2.ChannelListConfig((1, 2, 3, 4), sm2.main_time_code(0.03), sm2.inter_pulse_code(0.008))
CAL = RecruitmentCalibration('pulse_width', 60.0, 350.0, 60.0, 15.0, 80.0, 300.0, 33.0)
PULSES = [(0, 200, 40)] * 4


def test_device_watchdog_stops_stimulation_after_1200_ms():
    sent = []
    dev = RehaStim2Device(sent.append, 0.0)
    dev.poll(0.0)
    assert sm2.decode(sent[0]).command == sm2.INIT
    dev.receive(sm2.init_ack(0), 0.0)
    dev.receive(sm2.init_channel_list_mode(1, CFG), 0.01)
    dev.receive(sm2.start_channel_list_mode(2, PULSES), 0.02)
    assert dev.stimulating
    dev.poll(1.2)
    assert dev.stimulating
    dev.poll(1.2201)
    assert not dev.stimulating and dev.watchdog_expirations == 1
    assert sm2.decode(sent[-1]).command == sm2.INIT      # asks to reconnect


def test_the_device_models_keep_their_newest_packets_and_count_them_all():
    """A mock run of any length holds a bounded history; ``since`` finds what came after."""
    dev = RehaStim2Device(lambda data: None, 0.0, history=8)
    dev.receive(sm2.init_ack(0), 0.0)
    dev.receive(sm2.init_channel_list_mode(1, CFG), 0.01)
    mark = dev.received.count
    for k in range(20):
        dev.receive(sm2.start_channel_list_mode((2 + k) & 0xFF, PULSES), 0.02 + 0.02 * k)
    assert dev.received.count == 22 and len(dev.received) == 8
    assert [p.packet_number for _, p in dev.received] == list(range(14, 22))
    assert dev.received[-1][1].packet_number == 21 and dev.received[0][0] == pytest.approx(0.26)
    assert [p.packet_number for _, p in dev.received.since(mark + 17)] == [19, 20, 21]
    assert len(dev.received.since(mark)) == 8            # the 20 after it, as far as kept
    assert dev.received.since(dev.received.count) == []
    sm1_dev = RehaStimDevice(lambda data: None, 0.0, history=2)
    for k in range(3):
        sm1_dev.receive(sm1.stop_channel_list_mode(), 0.1 * k)
    assert sm1_dev.received.count == 3 and len(sm1_dev.received) == 2
    with pytest.raises(ValueError, match='at least 1'):
        ReceivedHistory(0)


def test_mock_keepalive_keeps_the_device_alive():
    """With zero output, or fresh updates, the keep-alive feeds the device watchdog."""
    t = tp.make_mock_transport(keepalive_s=0.5, host_deadman_s=0.3)
    t.open(CFG)
    try:
        t.update([(0, 0, 0)] * 4)
        time.sleep(1.7)                         # zero output: nothing to guard
        end = time.monotonic() + 1.7
        while time.monotonic() < end:           # fresh updates every 0.1 s
            t.update(PULSES)
            time.sleep(0.1)
        assert t.fault() is None and t.link.device.watchdog_expirations == 0
        assert t.link.device.stimulating
        times = [rx for rx, p in t.link.device.received]
        gaps = [b - a for a, b in zip(times, times[1:])]
        assert max(gaps) <= sm2.WATCHDOG_TIMEOUT_S / 2
        assert len(t.keepalive_times) >= 2
    finally:
        t.close()


@pytest.mark.parametrize('make', [tp.make_mock_transport, tp1.make_mock_sciencemode1_transport],
                         ids=['sciencemode2', 'sciencemode1'])
def test_stalled_caller_gets_no_keepalive_and_the_transport_stops(make, wait_until):
    """Updates cease while stimulating: no keep-alive, a stop within the host dead-man."""
    t = make(host_deadman_s=0.2)
    t.open(CFG)
    try:
        dev = t.link.device
        t.update(PULSES)
        last = time.monotonic()
        assert wait_until(lambda: t.fault() is not None, 2.0)
        assert t.fault().code == safety.FAULT_DEADMAN_TIMEOUT
        assert wait_until(lambda: not dev.stimulating, 0.1)
        stopped = time.monotonic() - last
        assert 0.2 <= stopped <= 0.35, stopped
        assert not getattr(t, 'keepalive_times', [])     # the stalled output was never fed
        time.sleep(1.5)
        assert not dev.stimulating
    finally:
        t.close()


@pytest.mark.parametrize('fault,code', [('no_ack', safety.FAULT_NO_ACK),
                                        ('negative_ack', safety.FAULT_NEGATIVE_ACK)])
def test_mock_ack_faults(fault, code):
    t = tp.make_mock_transport()
    t.open(CFG)
    try:
        t.link.device.inject(fault)
        with pytest.raises(tp.TransportFault) as info:
            t.update(PULSES)
        assert info.value.code == code and t.fault().code == code
        with pytest.raises(tp.TransportFault):   # stays faulted: no reconnect without reset
            t.update(PULSES)
    finally:
        t.close()


@pytest.mark.parametrize('fault,code', [('electrode_error', safety.FAULT_ELECTRODE_ERROR),
                                        ('emergency_stop', safety.FAULT_DEVICE_EMERGENCY_STOP)])
def test_mock_stimulation_errors(fault, code, wait_until):
    t = tp.make_mock_transport()
    t.open(CFG)
    try:
        t.update(PULSES)
        with t.link._lock:
            t.link.device.inject(fault)
        assert wait_until(lambda: t.fault() is not None)
        assert t.fault().code == code and not t.link.device.stimulating
    finally:
        t.close()


def test_mock_unplugged_is_device_lost(serial_protocol, wait_until):
    t = serial_protocol.make_mock()
    t.open(CFG)
    try:
        t.update(PULSES)
        t.link.unplug()
        assert wait_until(lambda: t.fault() is not None)
        assert t.fault().code == safety.FAULT_DEVICE_LOST
    finally:
        t.close()


def test_closing_while_stimulating_sends_stop(serial_protocol):
    t = serial_protocol.make_mock()
    t.open(CFG)
    t.update(PULSES)
    device = t.link.device
    assert device.stimulating
    t.close()
    assert serial_protocol.stopped(device)
    assert serial_protocol.commands(device)[-1] == serial_protocol.stop


def _serial_core(protocol, link):
    limits = safety.SafetyLimits([400.0] * 4, [70.0] * 4, [1e6] * 4, [1e6] * 4, 0.5)
    cfg = core.BridgeConfig(limits, (CAL,) * 4, frequency_hz=33.0)
    bc = core.BridgeCore(cfg, lambda: protocol.make_serial(link, init_timeout_s=3.0))
    bc.configure()
    bc.activate()
    return bc


@pytest.mark.parametrize('fault,code', [('no_ack', safety.FAULT_NO_ACK),
                                        ('negative_ack', safety.FAULT_NEGATIVE_ACK),
                                        ('garbage', safety.FAULT_GARBAGE_RESPONSE),
                                        ('vanish', safety.FAULT_DEVICE_LOST)])
def test_serial_faults_through_the_emulator_then_reset(tmp_path, serial_protocol, wait_until,
                                                       fault, code):
    link = str(tmp_path / 'stimulator')
    emu = serial_protocol.emulator(link)
    emu.start()
    bc = _serial_core(serial_protocol, link)
    try:
        delivered, reason = bc.handle_excitation([0.5] * 4)
        assert reason is None and emu.device.stimulating
        assert emu.device.pulses[0] == (0, 205, 60)      # recruitment inverse of u = 0.5
        if fault == 'vanish':
            emu.vanish()
            assert wait_until(lambda: bc.tick() is not None)
        else:
            emu.inject(fault)
            delivered, reason = bc.handle_excitation([0.6] * 4)
            assert delivered is not None and delivered.pulse_width_us == [0] * 4
            # The stop reached the device (within 1 s: before a RehaStim2 watchdog would act).
            assert wait_until(lambda: serial_protocol.stopped(emu.device), 1.0)
        st_ = bc.status()
        assert st_.state == core.STATE_FAULT and st_.fault == code, st_.fault_reason
        assert st_.pulse_width_us == [0.0] * 4
        assert bc.handle_excitation([0.5] * 4)[0] is None          # latched
        if fault == 'vanish':
            emu = serial_protocol.emulator(link)      # plug a device in again at the same path
            emu.start()
        else:
            emu.clear_faults()
        ok, message = bc.reset()
        assert ok, message
        delivered, reason = bc.handle_excitation([0.5] * 4)
        assert reason is None and wait_until(lambda: emu.device.stimulating)
    finally:
        bc.cleanup()
        assert wait_until(lambda: serial_protocol.stopped(emu.device), 1.0)  # cleanup: stop
        emu.stop()
    assert not os.path.exists(link)


def test_serial_open_fails_cleanly_without_a_device(tmp_path, serial_protocol):
    t = serial_protocol.make_serial(str(tmp_path / 'none'), init_timeout_s=0.2)
    with pytest.raises(tp.TransportError, match='cannot open serial port'):
        t.open(CFG)
    with pytest.raises(tp.TransportError, match='serial_port'):
        serial_protocol.make_serial('')
    emu = serial_protocol.emulator()
    port = emu.start()
    emu.inject('silent')
    t = serial_protocol.make_serial(port, init_timeout_s=0.3)
    try:
        with pytest.raises(tp.TransportError, match=serial_protocol.silent_open_error):
            t.open(CFG)
    finally:
        emu.stop()


EMULATOR_PRIORITY_CHILD = ('import os; from fes_stimulator_bridge.emulator import raise_priority; '
                           'print(raise_priority()); '
                           'print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)')


@pytest.mark.parametrize('asked,expected', [('10', 12), ('high', 1)])
def test_emulator_takes_two_above_the_loop_priority_asked(asked, expected):
    """The emulator answers ahead of the loop and the bridge: ``FES_LOOP_RT_PRIORITY`` + 2.

    A value that is no priority is named on stderr and ignored (the lowest real-time priority).
    Where real-time scheduling is not permitted the emulator says what it got instead.
    """
    out = subprocess.run([sys.executable, '-c', EMULATOR_PRIORITY_CHILD],
                         env=child_env({LOOP_RT_PRIORITY_ENV: asked}), text=True,
                         capture_output=True, timeout=60, check=True)
    said, policy = out.stdout.splitlines()
    if _realtime_permitted(expected):
        assert said == f'real-time round robin, priority {expected}'
        assert policy.split() == [str(os.SCHED_RR), str(expected)]
    else:
        assert 'real-time' not in said and policy.split()[0] == str(os.SCHED_OTHER)
    assert ('is not a priority in 1..99' in out.stderr) == (asked == 'high')
