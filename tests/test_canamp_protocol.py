"""The DBC protocol of drivers.canamp: it loads, every message round-trips, ids re-base per node,
and the frame-length arithmetic of the bus-load budget matches a bit-level reference."""

from __future__ import annotations

import random

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.canamp.protocol import (
    ALL_CHANNELS,
    AckResult,
    Command,
    Protocol,
    bus_load,
    database_for_node,
    decode_any,
    frame_bits,
    load_database,
)

MESSAGES = {"AmpCommand", "AmpAck", "AmpStatus", "HostHeartbeat", "NodeHeartbeat"}


def test_dbc_loads_with_the_documented_messages_ids_and_cycle_times():
    db = load_database()
    got = {m.name: (m.frame_id, m.length, m.cycle_time, tuple(m.senders)) for m in db.messages}
    assert got == {
        "AmpCommand": (0x101, 8, None, ("Host",)),
        "AmpAck": (0x181, 4, None, ("Amplifier",)),
        "AmpStatus": (0x201, 8, 20, ("Amplifier",)),
        "HostHeartbeat": (0x681, 4, 50, ("Host",)),
        "NodeHeartbeat": (0x701, 3, 50, ("Amplifier",)),
    }
    command = db.get_message_by_name("AmpCommand")
    assert command.is_multiplexed()
    choices = {int(k): str(v) for k, v in command.get_signal_by_name("Command").choices.items()}
    assert choices == {c.value: c.name for c in Command}
    results = db.get_message_by_name("AmpAck").get_signal_by_name("Result").choices
    assert {int(k): str(v) for k, v in results.items()} == {r.value: r.name for r in AckResult}


def test_the_dbc_file_parses_with_cantools_own_loader_from_disk(tmp_path):
    text = load_database().as_dbc_string()
    path = tmp_path / "copy.dbc"
    path.write_text(text)
    again = cantools.database.load_file(path)
    assert {m.name for m in again.messages} == MESSAGES


def _random_signals(message, rng: random.Random) -> dict:
    """Physical values on the signal's own grid (raw integers times scale plus offset)."""
    values = {}
    for signal in message.signals:
        if signal.multiplexer_ids is not None:
            continue
        values[signal.name] = _draw(signal, rng)
    if message.is_multiplexed():
        mux = rng.choice([c.value for c in Command])
        values["Command"] = mux
        for signal in message.signals:
            if signal.multiplexer_ids is not None and mux in signal.multiplexer_ids:
                values[signal.name] = _draw(signal, rng)
    return values


def _draw(signal, rng: random.Random):
    if signal.is_signed:
        lo, hi = -(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1
    else:
        lo, hi = 0, 2**signal.length - 1
    raw = rng.randint(lo, hi)
    value = raw * signal.scale + signal.offset
    return value if isinstance(signal.scale, float) else int(value)


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_every_message_round_trips_through_encode_and_decode(name):
    proto = Protocol(1)
    message = proto.database.get_message_by_name(name)
    rng = random.Random(name)
    for _ in range(200):
        values = _random_signals(message, rng)
        frame = proto.decode(proto.encode(name, **values))
        assert frame is not None and frame.name == name
        assert set(frame.signals) == set(values)
        for key, value in values.items():
            assert frame.signals[key] == pytest.approx(value, abs=1e-9), key


def test_a_status_frame_has_the_documented_byte_layout():
    msg = Protocol(1).encode(
        "AmpStatus", Channel=3, OutputVoltage=-12.34, CurrentMonitor=0.01, Temperature=45,
        Enabled=1, OverTemperature=0, OverCurrent=1, OutputTrip=0, LimitActive=1, HostLost=0,
        Counter=9,
    )
    assert msg.arbitration_id == 0x201 and msg.dlc == 8 and not msg.is_extended_id
    # channel; -1234 as int16 LE; 1000 as int16 LE; 45 + 40; flags bits 0, 2, 4; counter
    assert bytes(msg.data) == bytes([3, 0x2E, 0xFB, 0xE8, 0x03, 85, 0b10101, 9])


@given(node=st.integers(1, 127))
@settings(max_examples=40, deadline=None)
def test_ids_rebase_to_any_node_and_decode_back_to_that_node(node):
    proto = Protocol(node)
    msg = proto.encode("AmpCommand", Sequence=1, Command=Command.ENABLE, Channel=ALL_CHANNELS)
    assert msg.arbitration_id == 0x100 | node
    assert proto.decode(msg).node_id == node
    assert Protocol(1 + node % 127).decode(msg) is None  # another node ignores it
    assert decode_any(msg).node_id == node
    rebased = database_for_node(node).get_message_by_name("AmpStatus")
    assert rebased.frame_id == 0x200 | node


def test_out_of_range_values_and_bad_node_ids_are_refused_with_their_name():
    proto = Protocol(1)
    with pytest.raises(ValueError, match="AmpCommand"):
        proto.encode("AmpCommand", Sequence=1, Command=Command.SET_GAIN, Channel=0, Gain=700.0)
    for bad in (0, 128, 1.5, True):
        with pytest.raises(ValueError, match="node_id"):
            Protocol(bad)


def test_frames_of_other_protocols_and_error_frames_are_not_decoded():
    proto = Protocol(1)
    assert proto.decode(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)) \
        is None
    assert proto.decode(can.Message(is_error_frame=True, arbitration_id=0x40)) is None
    assert proto.decode(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=True)) \
        is None
    assert proto.decode(can.Message(arbitration_id=0x201, data=bytes(3), is_extended_id=False)) \
        is None


# -- frame lengths against a bit-level reference -------------------------------------------------


def _crc15(bits: list[int]) -> list[int]:
    """The CAN CRC-15 (polynomial 0x4599, ISO 11898-1) of a bit sequence, MSB first."""
    crc = 0
    for bit in bits:
        top = ((crc >> 14) & 1) ^ bit
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= 0x4599
    return [(crc >> (14 - i)) & 1 for i in range(15)]


def _stuffed_length(arbitration_id: int, data: bytes) -> int:
    """Bits of a standard data frame on the wire, by building it and stuffing it bit by bit."""
    dlc = len(data)
    bits = [0]  # SOF
    bits += [(arbitration_id >> (10 - i)) & 1 for i in range(11)]
    bits += [0, 0, 0]  # RTR, IDE, r0
    bits += [(dlc >> (3 - i)) & 1 for i in range(4)]
    for byte in data:
        bits += [(byte >> (7 - i)) & 1 for i in range(8)]
    bits += _crc15(bits)
    stuffed, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            stuffed += 1
            last, run = 1 - bit, 1  # the stuff bit starts a new run
    # CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3)
    return len(bits) + stuffed + 1 + 2 + 7 + 3


def test_frame_bits_are_the_published_values():
    # Davis et al. (2007): 135 bits for 8 bytes standard, 160 for 8 bytes extended, worst case.
    assert frame_bits(8) == 135
    assert frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 55
    assert frame_bits(8, worst_case_stuffing=False) == 111
    with pytest.raises(ValueError, match="data_bytes"):
        frame_bits(9)


def test_real_stuffed_frames_lie_between_the_nominal_and_worst_case_lengths():
    rng = random.Random(7)
    proto = Protocol(1)
    worst_seen = 0
    for _ in range(2000):
        dlc = rng.randint(0, 8)
        data = bytes(rng.choice([0x00, 0xFF, 0x0F, 0xF0, rng.randrange(256)]) for _ in range(dlc))
        arb = rng.randrange(0x800)
        length = _stuffed_length(arb, data)
        assert frame_bits(dlc, worst_case_stuffing=False) <= length <= frame_bits(dlc)
        worst_seen = max(worst_seen, length - frame_bits(dlc, worst_case_stuffing=False))
    assert worst_seen > 5  # the reference does stuff
    status = proto.encode("AmpStatus", Channel=0, OutputVoltage=0.0, CurrentMonitor=0.0,
                          Temperature=-40, Enabled=0, OverTemperature=0, OverCurrent=0,
                          OutputTrip=0, LimitActive=0, HostLost=0, Counter=0)
    assert _stuffed_length(status.arbitration_id, bytes(status.data)) <= frame_bits(8)


def test_bus_load_of_25_channels_at_50_hz_fits_a_1_mbit_bus():
    load = bus_load(25, status_period_s=0.02, heartbeat_period_s=0.05)
    # 1250 status frames of 135 bits + 20 host (95 bits) + 20 node heartbeats (85 bits) per s
    assert load.frames_per_s == pytest.approx(1290.0)
    assert load.bits_per_s == pytest.approx(1250 * 135 + 20 * 95 + 20 * 85)
    assert load.max_frames_per_s == pytest.approx(1e6 / 135)
    assert load.bit_ratio == pytest.approx(0.17235)
    assert load.frame_ratio < 0.2
    with pytest.raises(ValueError, match="channels"):
        bus_load(40)
    with pytest.raises(ValueError, match="status_period_s"):
        bus_load(2, status_period_s=0.0)
