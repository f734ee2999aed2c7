"""The rig's in-process bus (`inproc`, can_dbc/inproc.py) beside python-can's `virtual`: every
semantic a controller can see, asserted the same way on both (parametrized over the interface),
then what only `inproc` does (one shared frame, no copy; a blocked recv woken by shutdown)."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from can_dbc.bus import IN_PROCESS, in_process, open_bus
from can_dbc.inproc import INTERFACE, InProcessBus

BOTH = pytest.mark.parametrize("interface", [INTERFACE, "virtual"])


@dataclass
class BusSettings:
    interface: str
    channel: str
    bitrate: int = 1_000_000


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4()}"


@pytest.fixture
def buses(channel: str) -> Iterator:
    """`open(interface, **kwargs)`: a bus on the test's own channel, shut down after the test."""
    opened: list[can.BusABC] = []

    def open_(interface: str, **kwargs) -> can.BusABC:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
        opened.append(bus)
        return bus

    yield open_
    for bus in opened:
        bus.shutdown()


def frame(i: int, **kw) -> can.Message:
    """Frame number `i` (its payload), a standard ID unless `kw` says otherwise."""
    return can.Message(
        **{"arbitration_id": 0x100 + i % 16, "is_extended_id": False, **kw}, data=i.to_bytes(4, "little")
    )


def drain(bus: can.BusABC, timeout: float = 0.0) -> list[can.Message]:
    """The frames waiting on `bus`. With filters, give a `timeout`: BusABC.recv(0.0) ends with
    None at the first frame the filters drop, whatever waits behind it."""
    return list(iter(lambda: bus.recv(timeout), None))


def test_python_can_opens_it_by_its_entry_point(channel):
    with can.Bus(interface=INTERFACE, channel=channel) as bus:
        assert isinstance(bus, InProcessBus) and INTERFACE in can.VALID_INTERFACES
        assert channel in bus.channel_info and str(bus) == bus.channel_info


def test_one_predicate_knows_the_in_process_interfaces():
    assert sorted(IN_PROCESS) == sorted([INTERFACE, "virtual"])
    assert in_process(INTERFACE) and in_process("virtual")
    assert not in_process("socketcan") and not in_process("pcan")


@BOTH
def test_recv_polls_waits_for_its_timeout_and_waits_forever_for_none(interface, buses):
    tx, rx = buses(interface), buses(interface)
    assert rx.recv(0.0) is None
    t0 = time.monotonic()
    assert rx.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.049, "a timeout is waited out"
    threading.Timer(0.05, tx.send, args=(frame(1),)).start()
    got = rx.recv(None)  # nothing but the frame ends this wait
    assert got is not None and bytes(got.data) == bytes(frame(1).data)


@BOTH
def test_frames_arrive_in_order_with_their_fields(interface, buses, channel):
    tx, rx = buses(interface, preserve_timestamps=True), buses(interface)
    sent = [frame(i, timestamp=10.0 + i) for i in range(200)]
    sent.append(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01", timestamp=1.0))
    sent.append(can.Message(arbitration_id=0x77, is_remote_frame=True, dlc=4, timestamp=2.0))
    for m in sent:
        tx.send(m)
    got = drain(rx)
    fields = ("arbitration_id", "is_extended_id", "is_remote_frame", "dlc", "timestamp")
    assert [tuple(getattr(m, f) for f in fields) for m in got] == [tuple(getattr(m, f) for f in fields) for m in sent]
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]
    assert all(m.is_rx and m.channel == channel for m in got)
    assert all(m.channel is None for m in sent), "the sender's frames are left as they were"


@BOTH
def test_without_preserve_timestamps_a_frame_carries_the_time_it_was_sent(interface, buses):
    tx, rx = buses(interface), buses(interface)
    before = time.time()
    tx.send(frame(1, timestamp=5.0))
    after = time.time()
    assert before <= rx.recv(0.0).timestamp <= after


@BOTH
def test_filters_pass_only_matching_frames_and_can_change(interface, buses):
    tx = buses(interface)
    rx = buses(interface, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
    tx.send(frame(1, arbitration_id=0x101))
    tx.send(frame(2, arbitration_id=0x102))
    tx.send(frame(3, arbitration_id=0x101, is_extended_id=True))  # the same number, extended: no match
    tx.send(frame(4, arbitration_id=0x101))
    assert [int.from_bytes(m.data, "little") for m in drain(rx, 0.01)] == [1, 4]
    tx.send(frame(9, arbitration_id=0x102))
    tx.send(frame(10, arbitration_id=0x101))
    assert rx.recv(0.0) is None, "a poll ends at a dropped frame"
    assert int.from_bytes(rx.recv(0.0).data, "little") == 10
    rx.set_filters([{"can_id": 0x100, "can_mask": 0x700}])  # any ID 0x1xx, either format
    tx.send(frame(5, arbitration_id=0x1FF))
    tx.send(frame(6, arbitration_id=0x2FF))
    tx.send(frame(7, arbitration_id=0x155, is_extended_id=True))
    assert [int.from_bytes(m.data, "little") for m in drain(rx, 0.01)] == [5, 7]
    tx.send(frame(8, arbitration_id=0x2FF))
    t0 = time.monotonic()
    assert rx.recv(0.05) is None, "a frame the filters drop does not end the wait"
    assert time.monotonic() - t0 >= 0.049


@BOTH
def test_own_messages_come_back_only_when_asked_marked_as_sent(interface, buses, channel):
    echo, quiet, other = buses(interface, receive_own_messages=True), buses(interface), buses(interface)
    echo.send(frame(1))
    quiet.send(frame(2))
    mine = drain(echo)
    assert [int.from_bytes(m.data, "little") for m in mine] == [1, 2]
    assert [m.is_rx for m in mine] == [False, True] and all(m.channel == channel for m in mine)
    assert [int.from_bytes(m.data, "little") for m in drain(quiet)] == [1]
    assert [(int.from_bytes(m.data, "little"), m.is_rx) for m in drain(other)] == [(1, True), (2, True)]


@BOTH
def test_every_other_bus_on_the_channel_gets_every_frame_and_no_other_channel_does(interface, buses):
    a, b, c = buses(interface), buses(interface), buses(interface)
    with can.Bus(interface=interface, channel=f"other-{uuid.uuid4()}") as elsewhere:
        a.send(frame(1))
        b.send(frame(2))
        c.send(frame(3))
        assert elsewhere.recv(0.0) is None
    assert [int.from_bytes(m.data, "little") for m in drain(a)] == [2, 3]
    assert [int.from_bytes(m.data, "little") for m in drain(b)] == [1, 3]
    assert [int.from_bytes(m.data, "little") for m in drain(c)] == [1, 2]


@BOTH
def test_state_fileno_and_protocol_are_python_cans_defaults(interface, buses):
    bus = buses(interface)
    assert bus.state is can.BusState.ACTIVE and bus.protocol is can.CanProtocol.CAN_20
    with pytest.raises(NotImplementedError):
        bus.state = can.BusState.PASSIVE
    with pytest.raises(NotImplementedError):
        bus.fileno()
    assert buses(interface, protocol=can.CanProtocol.CAN_FD).protocol is can.CanProtocol.CAN_FD


@BOTH
def test_a_shut_down_bus_refuses_send_and_recv_and_leaves_the_channel(interface, buses):
    a, b, c = buses(interface), buses(interface), buses(interface)
    b.send(frame(0))  # waiting in a's queue when it shuts down
    a.shutdown()
    a.shutdown()  # twice is harmless
    with pytest.raises(can.CanOperationError):
        a.send(frame(1))
    with pytest.raises(can.CanOperationError):
        a.recv(0.0)
    b.send(frame(2))
    assert [int.from_bytes(m.data, "little") for m in drain(c)] == [0, 2], "the others carry on"
    with buses(interface) as d:
        d.send(frame(3))
    with pytest.raises(can.CanOperationError):
        d.send(frame(4))


@BOTH
def test_a_notifier_reads_it_in_a_thread_for_its_listeners(interface, buses):
    tx, rx = buses(interface), buses(interface)
    reader = can.BufferedReader()
    seen: list[int] = []

    class Counter(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            seen.append(int.from_bytes(msg.data, "little"))

    notifier = can.Notifier(rx, [reader, Counter()], timeout=0.01)
    try:
        for i in range(50):
            tx.send(frame(i))
        got = [reader.get_message(timeout=5.0) for _ in range(50)]
    finally:
        notifier.stop()
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(50))
    assert seen == list(range(50))


@BOTH
def test_concurrent_senders_and_a_blocking_receiver_lose_nothing(interface, buses):
    """Two threads send while a third receives with blocking recvs: every frame arrives once, and
    each sender's frames in the order it sent them."""
    rx, n = buses(interface), 5000
    senders = {1: buses(interface), 2: buses(interface)}
    got: list[tuple[int, int]] = []

    def receive() -> None:
        while len(got) < 2 * n and (m := rx.recv(5.0)) is not None:
            got.append((m.arbitration_id, int.from_bytes(m.data, "little")))

    def send(key: int) -> None:
        for i in range(n):
            senders[key].send(can.Message(arbitration_id=key, data=i.to_bytes(4, "little")))
            if i % 500 == 0:
                time.sleep(0.001)  # let the receiver drain and block again

    threads = [threading.Thread(target=receive), *(threading.Thread(target=send, args=(k,)) for k in senders)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert len(got) == 2 * n
    for key in senders:
        assert [i for k, i in got if k == key] == list(range(n))


@BOTH
def test_open_bus_gives_the_rigs_settings(interface, channel):
    settings = BusSettings(interface, channel)
    with open_bus(settings, receive_ids=[0x101]) as rx, open_bus(settings, simulated_time=True) as tx:
        tx.send(frame(1, arbitration_id=0x100, timestamp=3.0))
        tx.send(frame(2, arbitration_id=0x101, timestamp=4.0))
        got = drain(rx, 0.01)
    assert [(m.arbitration_id, m.timestamp) for m in got] == [(0x101, 4.0)], "filtered; the time the sender stamped"


# -- what only inproc does ----------------------------------------------------------------------------


def test_inproc_delivers_one_shared_frame_with_the_senders_payload(buses):
    """No copy: one frame object for every receiver, holding the sent payload itself (frames are
    never changed once sent), where virtual deep-copies for each."""
    tx, a, b = buses(INTERFACE), buses(INTERFACE), buses(INTERFACE)
    sent = frame(1)
    tx.send(sent)
    got_a, got_b = a.recv(0.0), b.recv(0.0)
    assert got_a is got_b and got_a is not sent and got_a.data is sent.data


def test_inproc_wakes_a_blocked_recv_when_it_shuts_down(buses):
    """virtual leaves it waiting out its timeout (forever for None); inproc raises at once."""
    bus = buses(INTERFACE)
    raised: list[BaseException] = []

    def wait() -> None:
        try:
            bus.recv(None)
        except can.CanOperationError as e:
            raised.append(e)

    waiter = threading.Thread(target=wait)
    waiter.start()
    time.sleep(0.05)
    bus.shutdown()
    waiter.join(10.0)
    assert not waiter.is_alive() and len(raised) == 1
