"""The relay's WAN faults: the pure schedule (jitter, loss, bandwidth, flap, seeds) and real TCP
through a relay and through a `hilmesh relay` child (cuts on signals, flapping, bad options)."""

from __future__ import annotations

import os
import re
import signal
import socket
import statistics
import threading
import time
from collections.abc import Iterator

import pytest

from hilmesh.mesh.linkfaults import MIN_RTO, SEGMENT, LinkFaults
from hilmesh.mesh.relay import DelayRelay
from tests.conftest import Spawner, wait_until
from tests.mesh.test_relay import Echo, connect, round_trips


@pytest.fixture
def echo() -> Iterator[Echo]:
    server = Echo()
    yield server
    server.close()


def _schedule(faults: LinkFaults, n: int, size: int = 200, every: float = 0.001) -> list[float]:
    shaper = faults.shaper(1, True)
    return [shaper.due(i * every, size) - i * every for i in range(n)]


def test_jitter_stays_in_its_band_and_never_overtakes() -> None:
    f = LinkFaults(delay=0.025, jitter=0.005, seed=3)
    shaper = f.shaper(1, True)
    dues = [shaper.due(i * 0.002, 100) for i in range(2000)]
    assert dues == sorted(dues), "a chunk overtook the one before it"
    late = [d - i * 0.002 for i, d in enumerate(dues)]
    assert min(late) >= 0.020 - 1e-9 and max(late) <= 0.030 + 1e-9
    assert statistics.pstdev(late) > 0.001  # it does vary


def test_the_same_seed_gives_the_same_schedule_another_seed_another() -> None:
    f = LinkFaults(delay=0.02, jitter=0.005, loss=0.05, seed=7)
    assert _schedule(f, 500) == _schedule(f, 500)
    assert _schedule(f, 500) != _schedule(LinkFaults(0.02, 0.005, 0.05, seed=8), 500)
    # Each direction and each connection draws its own.
    up, down = f.shaper(1, True), f.shaper(1, False)
    assert [up.due(0, 1) for _ in range(50)] != [down.due(0, 1) for _ in range(50)]


def test_loss_holds_a_chunk_one_retransmission_per_lost_segment_share() -> None:
    f = LinkFaults(delay=0.01, loss=0.01, seed=1)
    assert f.rto == pytest.approx(2 * 0.01 + MIN_RTO)
    shaper = f.shaper(1, True)
    n = 20000
    late = [shaper.due(i * 1.0, SEGMENT * 4) - i * 1.0 for i in range(n)]  # spaced: no queueing
    held = sum(1 for x in late if x > 0.1)
    assert held == shaper.retransmits
    expected = n * (1 - 0.99**4)  # a chunk of 4 segments loses one in about 3.9 %
    assert abs(held - expected) < 5 * expected**0.5
    assert all(x == pytest.approx(0.01) or x == pytest.approx(0.01 + f.rto) for x in late)


def test_bandwidth_spaces_chunks_by_their_serialisation() -> None:
    f = LinkFaults(delay=0.0, bandwidth=125_000)  # 1 Mbit/s
    shaper = f.shaper(1, True)
    dues = [shaper.due(0.0, 1250) for _ in range(100)]  # a burst of 100 x 1250 B at t = 0
    assert dues[-1] == pytest.approx(1.0)  # 125 kB at 125 kB/s
    assert f.read_size(65536) == SEGMENT  # 5 ms of 1 Mbit/s is under a segment


def test_flap_schedule() -> None:
    f = LinkFaults(flap_every=1.0, flap_down=0.25, flap_for=3.0)
    assert f.flap_at(0.1) == (True, 0.25)
    assert f.flap_at(0.5) == (False, 1.0)
    assert f.flap_at(2.3) == (False, None)  # the next cut would start at the end
    assert f.flap_at(3.5) == (False, None)
    assert LinkFaults(flap_every=2.0).flap_at(1.5) == (False, 2.0)  # down half by default


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"delay": 0.01, "jitter": 0.02}, "jitter"),
        ({"loss": 1.0}, "loss"),
        ({"bandwidth": 0}, "bandwidth"),
        ({"flap_every": 1.0, "flap_down": 1.0}, "flap_down"),
        ({"flap_every": -1.0}, "flap_every"),
    ],
)
def test_bad_faults_are_refused(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LinkFaults(**kw)


def _through(relay: DelayRelay, data: bytes) -> tuple[bytes, float]:
    """`data` sent through the relay to the echo and back; the time it took."""
    start = time.monotonic()
    with connect(relay.address) as sock:
        got = bytearray()

        def reader() -> None:
            while chunk := sock.recv(65536):
                got.extend(chunk)

        t = threading.Thread(target=reader)
        t.start()
        for i in range(0, len(data), 4096):
            sock.sendall(data[i : i + 4096])
        sock.shutdown(socket.SHUT_WR)
        t.join(30)
    return bytes(got), time.monotonic() - start


@pytest.mark.timeout(60)
def test_jitter_and_loss_keep_the_stream_whole_and_in_order(echo: Echo) -> None:
    faults = LinkFaults(delay=0.005, jitter=0.004, loss=0.002, retransmit=0.05, seed=5)
    data = os.urandom(1 << 20)
    with DelayRelay(echo.address, faults=faults) as relay:
        got, _ = _through(relay, data)
        rtts = round_trips(relay.address, 60)
    assert got == data
    assert relay.retransmits > 0  # about 700 segments each way: some were lost
    assert min(rtts) >= 2 * (0.005 - 0.004) and statistics.pstdev(rtts) > 0.0005


@pytest.mark.timeout(60)
def test_the_bandwidth_cap_holds_through_real_sockets(echo: Echo) -> None:
    data = os.urandom(256 << 10)
    faults = LinkFaults(bandwidth=1_000_000)  # 8 Mbit/s each way
    with DelayRelay(echo.address, faults=faults) as relay:
        got, took = _through(relay, data)
    assert got == data
    assert took >= 0.25  # 256 KiB at 1 MB/s, at least; both ways overlap
    print(f"\n256 KiB echoed at 8 Mbit/s in {took:.2f} s")


@pytest.mark.timeout(60)
def test_a_held_cut_keeps_the_connection_and_passes_on_after(echo: Echo) -> None:
    with DelayRelay(echo.address, 0.001) as relay, connect(relay.address) as sock:
        assert round_trips(relay.address, 1)
        relay.cut(hold=True)
        sock.sendall(b"during the cut")
        sock.settimeout(0.5)
        with pytest.raises(TimeoutError):
            sock.recv(64)  # nothing passes
        refused = connect(relay.address)
        refused.settimeout(5)
        assert refused.recv(1) == b""
        refused.close()
        relay.restore()
        sock.settimeout(5)
        got = b""
        while len(got) < 14:
            got += sock.recv(64)
        assert got == b"during the cut"
    (outage,) = relay.outages
    assert outage.end is not None and outage.end - outage.start >= 0.5
    assert relay.refused == 1 and relay.dropped_bytes == 0


@pytest.mark.timeout(60)
def test_flapping_cuts_on_schedule_counts_drops_and_stays_bounded(echo: Echo) -> None:
    faults = LinkFaults(delay=0.002, flap_every=0.4, flap_down=0.15, flap_for=2.0)
    before = threading.active_count()
    relay = DelayRelay(echo.address, faults=faults, max_buffer=64 << 10).start()
    stop = threading.Event()
    sent = [0]

    def sender() -> None:  # reconnects and streams, as a Zenoh link would
        while not stop.is_set():
            try:
                with connect(relay.address) as sock:
                    sock.settimeout(0.2)
                    while not stop.is_set():
                        sock.sendall(b"z" * 8192)
                        sent[0] += 8192
                        sock.recv(65536)
            except OSError:
                time.sleep(0.02)

    t = threading.Thread(target=sender)
    t.start()
    try:
        wait_until(lambda: len(relay.outages) >= 5 and not relay.down, 10, interval=0.05)
        assert relay.held() <= 2 * ((64 << 10) + 65536)
        time.sleep(0.5)
        assert len(relay.outages) == 5  # the flap has ended: the link stays up
    finally:
        stop.set()
        t.join(5)
        relay.close()
    assert all(o.end is not None and 0.1 < o.end - o.start < 0.4 for o in relay.outages)
    assert relay.connections >= 5 and sent[0] > 0
    print(f"\nflap: {relay.connections} connections, {relay.dropped_bytes} bytes dropped")
    wait_until(lambda: threading.active_count() <= before + len(echo.conns), 5)


@pytest.mark.timeout(60)
def test_the_relay_command_cuts_on_signals_and_says_when(spawn: Spawner, echo: Echo) -> None:
    host, port = echo.address
    proc = spawn.hilmesh(
        "relay", "--to", f"{host}:{port}", "--delay-ms", "5", "--jitter-ms", "2",
        "--loss", "1 %", "--bandwidth", "20 Mbit/s", "--seed", "4",
    )  # fmt: skip
    said = r"listening on 127\.0\.0\.1:(\d+) .* 5 \+- 2 ms each way"
    m = re.search(said, proc.wait_line(said, timeout=30))
    assert m is not None
    address = ("127.0.0.1", int(m.group(1)))
    assert len(round_trips(address, 5)) == 5
    start = len(proc.lines())
    proc.signal(signal.SIGUSR1)
    cut = proc.wait_line(r"link cut at \d+\.\d+", timeout=10, start=start)
    proc.signal(signal.SIGUSR2)
    back = proc.wait_line(r"link back at \d+\.\d+ after \d+\.\d+ s", timeout=10, start=start)
    assert float(back.split()[5]) >= float(cut.split()[-1])
    assert len(round_trips(address, 3)) == 3
    proc.signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    assert re.search(r"1 cuts, \d+ bytes dropped", proc.stderr_text()), proc.stderr_text()


@pytest.mark.parametrize(
    "extra, says",
    [
        (["--jitter-ms", "9"], "jitter"),
        (["--loss", "150 %"], "--loss"),
        (["--bandwidth", "3 kg"], "--bandwidth"),
        (["--flap-every", "1 s", "--flap-down", "2 s"], "flap_down"),
    ],
)
def test_bad_relay_options_are_one_line(spawn: Spawner, extra: list[str], says: str) -> None:
    proc = spawn.hilmesh("relay", "--to", "127.0.0.1:1", "--delay-ms", "5", *extra)
    assert proc.wait(timeout=30) == 2
    (line,) = proc.stderr_text().strip().splitlines()
    assert says in line, line
