"""The USB adapter model: how an FTDI chip hands the bus's bytes to the computer."""

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

from mav_sim_stub.dynamixel import DynamixelBusEmulator
from mav_sim_stub.dynamixel.adapter import UsbAdapter

BYTE_S = 10e-6          # 1 Mbps, 10 bits per byte


def test_a_short_reply_waits_for_the_timer():
    usb = UsbAdapter(1.0)
    assert usb.feed(bytes(15), end_s=10.0, byte_s=BYTE_S) == []      # held
    (when, data), = usb.flush()
    assert data == bytes(15)
    # the timer started with the first byte here, so it runs out 1 ms after that byte came
    assert when == pytest.approx(10.0 - 14 * BYTE_S + 1e-3)


def test_a_long_reply_goes_in_full_packets_then_its_tail_on_the_timer():
    usb = UsbAdapter(16.0)
    data = bytes(range(104))                       # a Fast Sync Read of 12 servos' positions
    pieces = usb.feed(data, end_s=5.0, byte_s=BYTE_S)
    assert [(round(w, 6), len(d)) for w, d in pieces] == [(round(5.0 - 42 * BYTE_S, 6), 62)]
    (when, tail), = usb.flush()
    assert pieces[0][1] + tail == data
    assert when == pytest.approx(pieces[0][0] + 16e-3)     # a full packet restarted the timer


def test_bytes_that_come_after_the_timer_ran_out_go_in_the_next_piece():
    usb = UsbAdapter(1.0)
    assert usb.feed(b"ab", end_s=1.0, byte_s=BYTE_S) == []
    pieces = usb.feed(b"cd", end_s=1.0025, byte_s=BYTE_S)   # 2.5 ms later: the timer ran out between
    assert [d for _, d in pieces] == [b"ab"]
    assert [d for _, d in usb.flush()] == [b"cd"]


def test_the_timer_runs_on_its_own_grid():
    usb = UsbAdapter(2.0)
    usb.feed(b"x", end_s=0.0, byte_s=BYTE_S)
    (t1, _), = usb.flush()
    usb.feed(b"y", end_s=t1 + 0.0051, byte_s=BYTE_S)       # 5.1 ms after: the timer ran three more times
    (t2, _), = usb.flush()
    assert t2 - t1 == pytest.approx(6e-3)


def test_bad_timers_are_refused():
    for bad in (0.5, 300.0):
        with pytest.raises(ValueError, match="1-255 ms"):
            UsbAdapter(bad)
    with pytest.raises(ValueError, match="wire_time"):
        DynamixelBusEmulator({1: "MX-28"}, wire_time=False, adapter_latency_ms=1.0)


@pytest.mark.timeout(30)
def test_the_sdk_reads_through_the_adapter_and_the_pieces_are_the_adapters():
    ids = {i: "MX-64" for i in range(1, 13)}
    emu = DynamixelBusEmulator(ids, return_delay_us=0, adapter_latency_ms=2.0)
    port = PortHandler(emu.start())
    try:
        port.baudrate = 1_000_000
        assert port.openPort()
        ph = PacketHandler(2.0)
        sr = GroupSyncRead(port, ph, 132, 4)
        for i in ids:
            sr.addParam(i)
        emu.adapter_log.clear()
        assert sr.fastSyncRead() == COMM_SUCCESS
        assert [sr.getData(i, 132, 4) for i in (1, 12)] == [2048, 2048]
        (t62, n62), (t42, n42) = list(emu.adapter_log)
        assert (n62, n42) == (62, 42) and 0.0 < t42 - t62 <= 2e-3 + 1e-9
        assert sr.txRxPacket() == COMM_SUCCESS            # SyncRead: 12 packets of 15 bytes
        log = list(emu.adapter_log)
        sync = log[2:]
        assert sum(n for _, n in sync) == 180
        # where the timer's grid falls in the reply is chance, and so is how many full packets
        # it holds (a loaded machine spreads the replies over more timer periods: one full packet
        # in a CI run, two or more when idle), so each piece is checked against the rule: a full
        # packet goes as it fills and restarts the timer (the Fast Sync Read above has one); a
        # shorter piece goes when the timer runs out, a whole number of periods after its last start
        for (t0, _), (t1, n) in zip(log[1:-1], sync, strict=True):
            assert n <= 62
            if n < 62:
                periods = (t1 - t0) / 2e-3
                assert periods >= 1 - 1e-6 and periods == pytest.approx(round(periods), abs=1e-6)
    finally:
        port.closePort()
        emu.stop()
