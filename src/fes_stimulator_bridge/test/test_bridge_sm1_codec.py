"""ScienceMode1 codec: the protocol document's printed examples byte for byte, the bit layouts of
its tables, round trips, and which corrupted frames the additive checks can and cannot reject.
"""

from hypothesis import given, settings, strategies as st
import pytest

from fes_stimulator_bridge import sciencemode1 as sm1

# ---- Section 5.8 of the document: every printed example, hex and binary lines as printed ----
# (Binary lines keep the document's 'X' bits; its update example prints byte 11 with 7 digits,
# '0010000', kept as printed: its value is the printed hex 10.)
DOC_EXAMPLES = [
    ('single pulse example 1', sm1.single_pulse(3, 200, 120), 'E2 21 48 78',
     ['11100010', '0010XX01', '01001000', '01111000']),
    ('single pulse example 2', sm1.single_pulse(6, 221, 55), 'F9 51 5D 37',
     ['11111001', '0101XX01', '01011101', '00110111']),
    ('init example 1',
     sm1.init_channel_list_mode(sm1.InitParams.from_channels((1, 2, 5), 98, 7, 1, (5,))),
     '94 44 62 00 70 62',          # printed as "94 44 62 0 70 62"
     ['10010100', '01000100', '01100010', '0000XX00', '01110000', '01100010']),
    ('init example 2',
     sm1.init_channel_list_mode(sm1.InitParams.from_channels((2, 3, 6, 8), 31, 9, 2, (2, 3))),
     '99 29 40 61 10 1F',
     ['10011001', '00101001', '01000000', '0110XX01', '00010000', '00011111']),
    ('update example',
     sm1.update_channel_list_mode([(0, 100, 52), (2, 200, 55), (1, 300, 72), (1, 400, 92)]),
     'BB 00 64 34 41 48 37 22 2C 48 23 10 5C',
     ['10111011', '000XXX00', '01100100', '00110100', '010XXX01', '01001000', '00110111',
      '001XXX10', '00101100', '01001000', '001XXX11', '0010000', '01011100']),
]


@pytest.mark.parametrize('name,frame,hex_text,binary', DOC_EXAMPLES,
                         ids=[e[0] for e in DOC_EXAMPLES])
def test_document_examples_byte_for_byte(name, frame, hex_text, binary):
    assert frame == bytes.fromhex(hex_text)
    assert len(binary) == len(frame)
    for byte, line in zip(frame, binary):
        line = line.rjust(8, '0')
        mask = int(''.join('0' if c == 'X' else '1' for c in line), 2)
        assert byte & mask == int(line.replace('X', '0'), 2), (name, line, f'{byte:08b}')


def test_document_examples_decode_to_their_parameters():
    init = sm1.decode(bytes.fromhex('99 29 40 61 10 1F')).init
    assert (init.channel_stim, init.channel_lf, init.n_factor) == (166, 6, 2)
    assert init.active_channels == (2, 3, 6, 8) and init.low_frequency_channels == (2, 3)
    assert sm1.main_period_s(init.main_time) == pytest.approx(0.0165)   # "ts1 = 16.5 ms"
    assert sm1.group_time_s(init.group_time) == pytest.approx(0.006)    # "ts2 = 6 ms"
    init1 = sm1.decode(bytes.fromhex('94 44 62 00 70 62')).init
    assert (init1.channel_stim, init1.channel_lf, init1.main_time, init1.group_time,
            init1.n_factor) == (19, 16, 98, 7, 1)
    assert sm1.main_period_s(98) == pytest.approx(0.050)                # "ts1 = 50 ms"
    assert sm1.group_time_s(7) == pytest.approx(0.005)                  # "ts2 = 5 ms"
    update = sm1.decode(bytes.fromhex('BB 00 64 34 41 48 37 22 2C 48 23 10 5C'), 4)
    assert update.pulses == ((0, 100, 52), (2, 200, 55), (1, 300, 72), (1, 400, 92))
    assert sm1.decode(bytes.fromhex('E2 21 48 78')).single == (3, 200, 120)
    assert sm1.decode(bytes.fromhex('F9 51 5D 37')).single == (6, 221, 55)


def test_document_checksums_and_acknowledgements():
    # The sums the document prints (its text has slips: "51" for 55, "141" for 214, "28" for
    # the 27 it then writes in binary); the bytes use the correct sums.
    assert (2 + 200 + 120) % 32 == 2 and (5 + 221 + 55) % 32 == 25
    assert 98 + 7 + 1 + 19 + 16 == 141 and 141 % 8 == 5
    assert 31 + 9 + 166 + 6 + 2 == 214 == 0b11010110 and 214 % 8 == 6
    assert 1275 % 32 == 27 == 0b11011
    assert sm1.init_channel_list_mode(sm1.InitParams(166, 31, 9, 2, 6))[0] >> 2 & 7 == 6
    # "The return value would be in hex C1 if no error occurred else C0."
    assert sm1.ack(sm1.IDENT_SINGLE_PULSE, True) == b'\xC1'
    assert sm1.ack(sm1.IDENT_SINGLE_PULSE, False) == b'\xC0'
    assert sm1.decode_ack(0xC1) == (sm1.IDENT_SINGLE_PULSE, True)
    assert sm1.decode_ack(0x40) == (sm1.IDENT_UPDATE, False)
    assert sm1.decode_ack(0x01) == (sm1.IDENT_INIT, True)     # an init's ack has bit 7 clear
    with pytest.raises(sm1.FrameError, match='bits 5-1'):
        sm1.decode_ack(0xC3)
    # Table 9: the stop command is the single byte 1 10 00000.
    assert sm1.stop_channel_list_mode() == bytes((0b11000000,))


# ---- Bit layouts of tables 5, 7, 9 and 11, written out as the document prints them -----------
# Each byte MSB (bit 7) first; 'I' Ident, 'C' check, 'N' N_Factor, 'S' Channel_Stim,
# 'L' Channel_Lf, 'G' Group_Time, 'M' Main_Time, 'O' mode, 'W' pulse width, 'A' current,
# 'H' channel number, 'X' no meaning, '0'/'1' fixed.
INIT_LAYOUT = ['1 I1 I0 C2 C1 C0 N2 N1', '0 N0 S7 S6 S5 S4 S3 S2', '0 S1 S0 L7 L6 L5 L4 L3',
               '0 L2 L1 L0 X X G4 G3', '0 G2 G1 G0 M10 M9 M8 M7', '0 M6 M5 M4 M3 M2 M1 M0']
UPDATE_HEAD = ['1 I1 I0 C4 C3 C2 C1 C0']
UPDATE_CHANNEL = ['0 O1 O0 X X X W8 W7', '0 W6 W5 W4 W3 W2 W1 W0', '0 A6 A5 A4 A3 A2 A1 A0']
SINGLE_LAYOUT = ['1 I1 I0 C4 C3 C2 C1 C0', '0 H2 H1 H0 X X W8 W7', '0 W6 W5 W4 W3 W2 W1 W0',
                 '0 A6 A5 A4 A3 A2 A1 A0']


def _cells(layout, channels=0):
    """(byte, bit, field, field bit, channel block) for every bit of a frame."""
    rows = list(layout) if channels == 0 else UPDATE_HEAD + UPDATE_CHANNEL * channels
    out = []
    for i, row in enumerate(rows):
        block = (i - 1) // 3 if channels else 0
        for j, cell in enumerate(row.split()):
            bit = 7 - j
            if cell in ('0', '1', 'X'):
                out.append((i, bit, cell, None, block))
            else:
                out.append((i, bit, cell[0], int(cell[1:]), block))
    return out


def _expected_bit(cell, fields):
    _, _, name, k, block = cell
    if name in ('0', '1'):
        return int(name)
    if name == 'X':
        return None
    value = fields[name][block] if isinstance(fields[name], list) else fields[name]
    return (value >> k) & 1


init_fields = st.builds(sm1.InitParams, st.integers(1, 255), st.integers(0, 2047),
                        st.integers(0, 31), st.integers(0, 7), st.integers(0, 255))
pulse_width = st.one_of(st.just(0), st.integers(10, 500))
pulse = st.tuples(st.integers(0, 2), pulse_width, st.integers(0, sm1.MAX_CURRENT_MA))


def _init_fields(p):
    return {'I': 0, 'C': p.checksum, 'N': p.n_factor, 'S': p.channel_stim, 'L': p.channel_lf,
            'G': p.group_time, 'M': p.main_time}


def _update_fields(pulses):
    return {'I': 1, 'C': sum(m + w + a for m, w, a in pulses) % 32,
            'O': [m for m, _, _ in pulses], 'W': [w for _, w, _ in pulses],
            'A': [a for _, _, a in pulses]}


def _single_fields(channel, width, current):
    return {'I': 3, 'C': (channel - 1 + width + current) % 32, 'H': channel - 1, 'W': width,
            'A': current}


def _check_layout(frame, cells, fields):
    assert len(frame) == max(c[0] for c in cells) + 1
    for cell in cells:
        expected = _expected_bit(cell, fields)
        if expected is not None:
            assert (frame[cell[0]] >> cell[1]) & 1 == expected, cell


@settings(max_examples=200, deadline=None)
@given(init_fields)
def test_init_matches_table_5_bit_for_bit_and_round_trips(params):
    frame = sm1.init_channel_list_mode(params)
    _check_layout(frame, _cells(INIT_LAYOUT), _init_fields(params))
    assert sm1.decode(frame).init == params


@settings(max_examples=200, deadline=None)
@given(st.lists(pulse, min_size=1, max_size=8))
def test_update_matches_table_7_bit_for_bit_and_round_trips(pulses):
    frame = sm1.update_channel_list_mode(pulses)
    _check_layout(frame, _cells(None, len(pulses)), _update_fields(pulses))
    assert list(sm1.decode(frame, len(pulses)).pulses) == pulses


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 8), pulse_width, st.integers(0, sm1.MAX_CURRENT_MA))
def test_single_pulse_matches_table_11_bit_for_bit_and_round_trips(channel, width, current):
    frame = sm1.single_pulse(channel, width, current)
    _check_layout(frame, _cells(SINGLE_LAYOUT), _single_fields(channel, width, current))
    assert sm1.decode(frame).single == (channel, width, current)


def _valid(name, value):
    if name == 'W':
        return value == 0 or 10 <= value <= 500
    if name == 'A':
        return value <= sm1.MAX_CURRENT_MA
    if name == 'O':
        return value <= 2
    if name == 'S':
        return value != 0
    return True


def _flip_case(draw):
    kind = draw(st.sampled_from(['init', 'update', 'single']))
    if kind == 'init':
        params = draw(init_fields)
        return kind, sm1.init_channel_list_mode(params), _cells(INIT_LAYOUT), \
            _init_fields(params), 8, None
    if kind == 'update':
        pulses = draw(st.lists(pulse, min_size=1, max_size=8))
        return kind, sm1.update_channel_list_mode(pulses), _cells(None, len(pulses)), \
            _update_fields(pulses), 32, len(pulses)
    args = (draw(st.integers(1, 8)), draw(pulse_width), draw(st.integers(0, 126)))
    return kind, sm1.single_pulse(*args), _cells(SINGLE_LAYOUT), _single_fields(*args), 32, None


@settings(max_examples=600, deadline=None)
@given(st.data())
def test_single_bit_flips_rejected_exactly_when_the_additive_check_can_see_them(data):
    kind, frame, cells, fields, modulus, channels = _flip_case(data.draw)
    cells = [c for c in cells if c[2] != 'I']   # Ident flips change the command: see below
    byte, bit, name, k, block = data.draw(st.sampled_from(cells))
    corrupted = bytearray(frame)
    corrupted[byte] ^= 1 << bit
    corrupted = bytes(corrupted)
    if name in ('0', '1', 'C'):
        detected = True                          # start-bit structure or the check itself
    elif name == 'X':
        detected = False
    else:
        values = fields[name]
        old = values[block] if isinstance(values, list) else values
        detected = (1 << k) % modulus != 0 or not _valid(name, old ^ (1 << k))
    if detected:
        with pytest.raises(sm1.FrameError):
            sm1.decode(corrupted, channels)
    else:
        # Not detected: the frame decodes, to the flipped value (or unchanged for an X bit).
        command = sm1.decode(corrupted, channels)
        assert command.ident == sm1.ident_of(frame[0])
        if name == 'X':
            assert command == sm1.decode(frame, channels)


def test_undetectable_flips_named_in_the_module_docstring():
    # Init: the Channel_Stim bit of channel 4 (weight 8 = 0 mod 8) turns channel 4 on unseen.
    frame = bytearray(sm1.init_channel_list_mode(sm1.InitParams.from_channels((1, 2), 38, 13)))
    frame[1] ^= 1 << 1                                      # S3 sits in byte 1, bit 1
    assert sm1.decode(bytes(frame)).init.active_channels == (1, 2, 4)
    # Update: pulse-width bit 5 (weight 32) goes through: 200 us becomes 232 us.
    frame = bytearray(sm1.update_channel_list_mode([(0, 200, 40)]))
    frame[2] ^= 1 << 5
    assert sm1.decode(bytes(frame), 1).pulses == ((0, 232, 40),)


def test_corrupted_frames_name_the_problem():
    good = sm1.update_channel_list_mode([(0, 200, 40), (0, 100, 20)])
    with pytest.raises(sm1.FrameError, match='check'):
        sm1.decode(good[:2] + bytes((good[2] ^ 1,)) + good[3:], 2)
    with pytest.raises(sm1.FrameError, match='expected 7'):
        sm1.decode(good[:-1], 2)
    with pytest.raises(sm1.FrameError, match='bit 7'):
        sm1.decode(good[:3] + bytes((good[3] | 0x80,)) + good[4:], 2)
    with pytest.raises(sm1.FrameError, match='before a channel list'):
        sm1.decode(good)
    with pytest.raises(sm1.FrameError, match='lacks the start bit'):
        sm1.decode_init(bytes((0x14,)) + sm1.init_channel_list_mode(
            sm1.InitParams(1, 38, 13))[1:])
    with pytest.raises(sm1.FrameError, match='not 0'):
        sm1.decode(b'\xC1')
    # Mode 3 with the check adjusted: a well-formed frame carrying an out-of-range value.
    raw = bytes((0x80 | 0x20 | ((3 + 100 + 10) % 32), 0x60, 100, 10))
    with pytest.raises(sm1.FrameError, match='pulse mode 3'):
        sm1.decode(raw, 1)
    # Pulse width 5 us (protocol range 0, 10-500) with a correct check.
    with pytest.raises(sm1.FrameError, match='pulse width 5'):
        sm1.decode(bytes((0xE0 | ((0 + 5 + 10) % 32), 0x00, 5, 10)))
    # Current 127 mA fits the 7-bit field but exceeds the device's 126 mA.
    with pytest.raises(sm1.FrameError, match='127 mA'):
        sm1.decode(bytes((0xE0 | ((0 + 100 + 127) % 32), 0x00, 100, 127)))


def test_encoders_refuse_out_of_range_values():
    with pytest.raises(ValueError, match='pulse width 501'):
        sm1.update_channel_list_mode([(0, 501, 10)])
    with pytest.raises(ValueError, match='pulse width 9'):
        sm1.single_pulse(1, 9, 10)
    with pytest.raises(ValueError, match='127 mA'):
        sm1.update_channel_list_mode([(0, 100, 127)])
    with pytest.raises(ValueError, match='integer'):
        sm1.update_channel_list_mode([(0, 100.0, 10)])
    with pytest.raises(ValueError, match='1-8'):
        sm1.update_channel_list_mode([])
    with pytest.raises(ValueError, match='channel 9'):
        sm1.single_pulse(9, 100, 10)
    with pytest.raises(ValueError, match='Group_Time 32'):
        sm1.init_channel_list_mode(sm1.InitParams(1, 38, 32))
    with pytest.raises(ValueError, match='select 1-8'):
        sm1.init_channel_list_mode(sm1.InitParams(0, 38, 13))
    with pytest.raises(ValueError, match='not active'):
        sm1.InitParams.from_channels((1, 2), 38, 13, 1, (3,))


def test_parser_chunks_garbage_restarts_and_update_lengths():
    init = sm1.init_channel_list_mode(sm1.InitParams.from_channels((2, 3, 6, 8), 31, 9))
    update = sm1.update_channel_list_mode([(0, 100, 52)] * 4)
    stream = b'\x12\x34' + init + update + sm1.STOP_FRAME + sm1.single_pulse(3, 200, 120)
    parser = sm1.FrameParser(active_channels=4)
    out = []
    for i in range(len(stream)):
        out += parser.feed(stream[i:i + 1])
    assert [c.ident for c, _, _ in out] == [0, 1, 2, 3]
    assert parser.garbage_bytes == 2
    # a start byte inside an unfinished frame discards it
    res = parser.feed(update[:5] + sm1.STOP_FRAME)
    assert res[0][0] is None and 'unfinished' in res[0][2] and res[1][0].ident == sm1.IDENT_STOP
    # an update before any init cannot be sized: reported once, its bytes skipped
    res = sm1.FrameParser().feed(update + sm1.STOP_FRAME)
    assert [(c is None, p is not None) for c, _, p in res] == [(True, True), (False, False)]


def test_interval_codes_and_timing_rules_of_section_4():
    assert sm1.main_time_code(0.050) == 98 and sm1.group_time_code(0.005) == 7
    assert sm1.main_time_code(0.0165) == 31 and sm1.group_time_code(0.006) == 9
    with pytest.raises(ValueError):
        sm1.group_time_code(0.0175)
    eight = list(range(1, 9))
    # "Using all 8 channels, a minimal group time t2 of 6 ms can be achieved"
    assert sm1.timing_problem(0.05, 0.006, [0] * 8, eight) is None
    assert 'below 1.5 ms x 4' in sm1.timing_problem(0.05, 0.0055, [0] * 8, eight)
    # "doublets ... with 180 Hz ... a minimal value of 13.5 ms for period t1"
    assert sm1.timing_problem(0.0135, 0.006, [1] * 8, eight) is None
    assert '13.5 ms' in sm1.timing_problem(0.0130, 0.006, [1] * 8, eight)
    assert 1 / 0.0135 == pytest.approx(74.1, abs=0.05)
    # The document's own update example puts a triplet into init example 2's list (t1 16.5 ms,
    # t2 6 ms), which its equation (2) does not allow (3 x 6 + 1.5 = 19.5 ms): the frame is
    # encodable, the bridge and the emulated device refuse that timing.
    assert '19.5 ms' in sm1.timing_problem(0.0165, 0.006, [0, 2, 1, 1], [2, 3, 6, 8])
    assert 'range 3-16 ms' in sm1.timing_problem(0.05, 0.0165, [0], [1])
