"""The bus helpers: congestion control by key, exact-key subscribers, endpoints, stamps."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest
import zenoh

from gpn_hil.hil.stack import free_port, wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.bus import (
    DAEMON_LEASE_S,
    LOCAL_ROUTER,
    NoStackError,
    declare_exact_subscriber,
    declare_publisher,
    endpoint_in_use,
    open_client_session,
    open_session,
)


@pytest.mark.parametrize("key", sorted(messages.KEY_TYPES))
def test_event_keys_block_and_streams_drop(key):
    with open_session(listen=[f"tcp/127.0.0.1:{free_port()}"]) as session:
        publisher = declare_publisher(session, key)
        expected = (
            zenoh.CongestionControl.BLOCK
            if key in messages.EVENT_KEYS
            else zenoh.CongestionControl.DROP
        )
        assert publisher.congestion_control == expected
        publisher.undeclare()


def test_every_result_reaches_a_subscriber_that_lags():
    """A burst of 64 KiB results to a subscriber that takes 2 ms per message: all of them arrive
    (with zenoh's default DROP, 72 of 1,000 did here)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    count = 300
    received: list[bytes] = []
    lock = threading.Lock()

    def slow(sample: zenoh.Sample) -> None:
        time.sleep(0.002)
        with lock:
            received.append(sample.payload.to_bytes())

    with open_session(listen=[endpoint]) as listener, open_session(connect=[endpoint]) as sender:
        subscriber = listener.declare_subscriber(messages.RESULTS_KEY, slow)
        publisher = declare_publisher(sender, messages.RESULTS_KEY)
        assert wait_until_matched(sender, messages.RESULTS_KEY, 30)
        payload = b"x" * 65536
        for _ in range(count):
            publisher.put(payload)
        assert wait_for(lambda: len(received) == count, 120), len(received)
        publisher.undeclare()
        subscriber.undeclare()


def test_an_exact_subscriber_refuses_wildcard_puts_that_overlap_its_key():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    accepted: list[str] = []
    refused: list[str] = []
    with open_session(listen=[endpoint]) as listener, open_session(connect=[endpoint]) as sender:
        subscriber = declare_exact_subscriber(
            listener, messages.THROW_KEY, lambda s: accepted.append(str(s.key_expr)), refused.append
        )
        assert wait_until_matched(sender, messages.THROW_KEY, 30)
        wildcards = ["robot/*/throw", "robot/**", "**", "*/right_arm/throw", "robot/right_arm/*"]
        for key in [*wildcards, messages.THROW_KEY]:
            sender.put(key, b"x", congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for(lambda: len(accepted) + len(refused) == len(wildcards) + 1, 30)
        subscriber.undeclare()
    assert accepted == [messages.THROW_KEY]
    assert sorted(refused) == sorted(
        f"message on {key} ignored: only {messages.THROW_KEY} itself is accepted"
        for key in wildcards
    )


def test_a_taken_port_is_seen_before_anything_starts():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        assert endpoint_in_use(endpoint)
    assert not endpoint_in_use(f"tcp/127.0.0.1:{free_port()}")
    assert not endpoint_in_use("udp/127.0.0.1:7447")  # only tcp is checked


def test_a_client_without_endpoints_connects_to_the_local_router():
    if endpoint_in_use(LOCAL_ROUTER):
        pytest.skip(f"something listens on {LOCAL_ROUTER} here")
    with pytest.raises(NoStackError, match=f"no stack at {LOCAL_ROUTER}: is `gpn-hil up` running"):
        open_client_session([], [])


@pytest.mark.parametrize(
    ("sent", "problem"),
    [
        (1000.0, None),
        (999.5, None),
        (1000.9, None),
        (998.0, "stale: stamped 2.00 s ago (max 1 s)"),
        (1000.0 + 86400, "future-stamped: 86400.00 s ahead of this clock (max 1 s)"),
        (float("nan"), "stamp nan is not a time"),
    ],
)
def test_stamps_are_bounded_on_both_sides(sent, problem):
    assert messages.stamp_problem(sent, now=1000.0, max_age_s=1.0) == problem


class SilentLink:
    """A TCP proxy to `port` that, once `cut()`, keeps every connection open but forwards
    nothing more: a cable pulled between routers, not a process that closes its socket."""

    def __init__(self, port: int) -> None:
        self.port, self.cut_event = port, threading.Event()
        self.connections: list[socket.socket] = []
        self.server = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp/127.0.0.1:{self.server.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def cut(self) -> None:
        self.cut_event.set()

    def _accept(self) -> None:
        while True:
            try:
                downstream, _ = self.server.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.port))
            self.connections += [downstream, upstream]
            for source, sink in ((downstream, upstream), (upstream, downstream)):
                threading.Thread(target=self._pump, args=(source, sink), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65536):
                if not self.cut_event.is_set():
                    sink.sendall(data)

    def close(self) -> None:
        """Close the connections too: a session behind a cut link then closes at once (else
        its close times out after 10 s with a ZError)."""
        with contextlib.suppress(OSError):
            self.server.shutdown(socket.SHUT_RDWR)  # wakes the accept() that waits
        self.server.close()
        for connection in self.connections:
            with contextlib.suppress(OSError):
                connection.shutdown(socket.SHUT_RDWR)
            connection.close()


def test_a_daemon_behind_a_cut_link_is_gone_within_its_lease():
    """Two daemons' tokens behind links cut at the same moment: the one that announces
    `DAEMON_LEASE_S` disappears for a client in under half the time zenoh's default lease
    (10 s) keeps the other (measured: 1.5 s against 9.0 s)."""
    port = free_port()
    gone: dict[str, float] = {}
    short_key, default_key = messages.PLANNER_ALIVE_KEY, "test/default-lease"

    def note(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            gone.setdefault(str(sample.key_expr), time.monotonic())

    # The router listens before the proxies bind: they take ports from the OS (port 0), which
    # may hand out the one `free_port` has just released (seen in CI: "Address already in use").
    router = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    short_link, default_link = SilentLink(port), SilentLink(port)
    with (
        router,
        open_session(connect=[short_link.endpoint], lease_s=DAEMON_LEASE_S) as daemon,
        open_session(connect=[default_link.endpoint]) as other,
        open_session(connect=[f"tcp/127.0.0.1:{port}"]) as client,
    ):
        tokens = [
            daemon.liveliness().declare_token(short_key),
            other.liveliness().declare_token(default_key),
        ]
        watcher = client.liveliness().declare_subscriber("**", note)
        try:
            for key in (short_key, default_key):
                assert wait_for(lambda key=key: _alive(client, key), 30), key
            cut = time.monotonic()
            short_link.cut()
            default_link.cut()
            assert wait_for(lambda: len(gone) == 2, 60), gone
            assert gone[short_key] - cut < 0.5 * (gone[default_key] - cut), gone
        finally:
            # Sessions behind a cut link close at once only when their sockets are closed.
            watcher.undeclare()
            short_link.close()
            default_link.close()
            for token in tokens:
                with contextlib.suppress(zenoh.ZError):  # its session's link is gone
                    token.undeclare()


def _alive(session: zenoh.Session, key: str) -> bool:
    """Whether a liveliness query on `key` finds a token."""
    return any(reply.ok is not None for reply in session.liveliness().get(key, timeout=1.0))


def test_a_lease_must_be_positive():
    with pytest.raises(ValueError, match="lease_s"):
        open_session(lease_s=0.0)
