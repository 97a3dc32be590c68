"""NatNet 4.1 over real UDP sockets on loopback: handshake, frames, malformed packets."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from tracking.frames import BALL_LABEL, FLAG_POINT_CLOUD_SOLVED, Marker, MocapFrame
from tracking.natnet import (
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_UNRECOGNIZED_REQUEST,
    NatNetClient,
    NatNetError,
    NatNetServer,
    connect_request,
    frame_packet,
    packet,
    parse_frame,
    split_packet,
)


def _frame(number: int, t: float) -> MocapFrame:
    ball = Marker(1, BALL_LABEL, np.array([0.5, -0.25, 1.125]), 0.0004, FLAG_POINT_CLOUD_SOLVED)
    return MocapFrame(number, t, (ball,), t)


def _receive(client: NatNetClient, timeout: float = 10.0) -> MocapFrame | None:
    # A hang guard, not a latency bound: a loaded machine may take seconds to deliver.
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        frame = client.receive()
        if frame is not None:
            return frame
    return None


def test_frame_packet_round_trip_and_layout() -> None:
    frame = _frame(42, 12.345678)
    data = frame_packet(frame, transmit_time=12.35)
    message_id, payload = split_packet(data)
    assert message_id == NAT_FRAMEOFDATA and len(payload) == struct.unpack_from("<H", data, 2)[0]
    # frame number, then five empty (count, size) sections, then the labelled-marker section.
    assert struct.unpack_from("<i10i2i", payload) == (42, *([0] * 10), 1, 26)
    parsed = parse_frame(payload, {1: BALL_LABEL}, received_time=99.0)
    assert parsed.frame_number == 42 and parsed.capture_time == pytest.approx(12.345678)
    (ball,) = parsed.markers
    np.testing.assert_allclose(ball.position, frame.markers[0].position, rtol=1e-6)
    assert ball.label == BALL_LABEL and ball.flags == FLAG_POINT_CLOUD_SOLVED
    assert ball.residual == pytest.approx(0.0004, rel=1e-5)
    assert parse_frame(payload, {}, 0.0).markers[0].label == "id:1"


@pytest.mark.parametrize(
    ("data", "kind"),
    [
        (b"\x07\x00", "short packet"),
        (struct.pack("<HH", NAT_FRAMEOFDATA, 400) + b"\0" * 20, "bad size field"),
        (struct.pack("<HH", NAT_FRAMEOFDATA, 2) + b"\0" * 20, "bad size field"),
        (struct.pack("<HH", 77, 0), "unknown message id"),
    ],
)
def test_malformed_packets_are_named(data: bytes, kind: str) -> None:
    with pytest.raises(NatNetError) as error:
        split_packet(data)
    assert error.value.kind == kind


def test_truncated_frame_is_an_error_not_a_crash() -> None:
    payload = split_packet(frame_packet(_frame(1, 1.0), 1.0))[1]
    with pytest.raises(NatNetError, match="truncated frame"):
        parse_frame(payload[:60], {1: BALL_LABEL}, 0.0)


def test_unicast_handshake_and_stream_survive_garbage() -> None:
    with (
        NatNetServer(address="127.0.0.1", command_port=0, data_port=0) as server,
        NatNetClient("127.0.0.1", server.command_port) as client,
    ):
        assert client.info.natnet_version == (4, 1, 0, 0)
        assert client.info.name == "gpn-hil emulated Motive"
        # Garbage at the server: counted, answered "unrecognized", and the server goes on.
        rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rogue.settimeout(2.0)
        for junk in (b"\x01", struct.pack("<HH", 55, 0), struct.pack("<HH", 0, 999)):
            rogue.sendto(junk, ("127.0.0.1", server.command_port))
            reply, _ = rogue.recvfrom(1024)
            assert split_packet(reply)[0] == NAT_UNRECOGNIZED_REQUEST
        rogue.close()
        assert sum(server.errors.values()) == 3
        for k in range(5):
            server.send(_frame(k, 1.0 + k / 120))
        received = [_receive(client) for _ in range(5)]
        assert [f.frame_number for f in received] == list(range(5))
        assert received[0].ball().label == BALL_LABEL


def test_client_counts_malformed_frames_and_keeps_reading() -> None:
    with (
        NatNetServer(address="127.0.0.1", command_port=0, data_port=0) as server,
        NatNetClient("127.0.0.1", server.command_port) as client,
    ):
        (address,) = server.clients
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        good = frame_packet(_frame(3, 2.0), 2.0)
        sender.sendto(good[:30], address)  # size field now disagrees
        sender.sendto(packet(NAT_FRAMEOFDATA, good[4:40]), address)  # truncated body
        sender.sendto(good, address)
        sender.close()
        frame = _receive(client)
        assert frame is not None and frame.frame_number == 3
        assert client.errors == {"bad size field": 1, "truncated frame": 1}


def test_raw_connect_gets_a_server_info_of_the_sdk_layout() -> None:
    with NatNetServer(address="127.0.0.1", command_port=0, data_port=1511) as server:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.settimeout(2.0)
        raw.sendto(connect_request(), ("127.0.0.1", server.command_port))
        data, _ = raw.recvfrom(65536)
        raw.close()
    message_id, payload = split_packet(data)
    assert message_id == 1 and len(payload) == 279
    assert bytes(payload[:23]) == b"gpn-hil emulated Motive" and bytes(payload[260:264]) == bytes(
        [4, 1, 0, 0]
    )
    clock, port, multicast = struct.unpack_from("<QHB", payload, 264)
    assert (clock, port, multicast) == (10_000_000, 1511, 0)


def test_server_keepalive_registers_a_unicast_client() -> None:
    with NatNetServer(address="127.0.0.1", command_port=0, data_port=0) as server:
        listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(10.0)
        listener.sendto(packet(NAT_KEEPALIVE), ("127.0.0.1", server.command_port))
        deadline = time.monotonic() + 10
        while not server.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        server.send(_frame(9, 3.0))
        data, _ = listener.recvfrom(65536)
        listener.close()
        assert parse_frame(split_packet(data)[1], {1: BALL_LABEL}, 0.0).frame_number == 9


def test_client_refuses_a_server_that_does_not_answer() -> None:
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    with pytest.raises(ConnectionError, match="no NatNet server answered"):
        NatNetClient("127.0.0.1", silent.getsockname()[1], timeout_s=0.3)
    silent.close()


def _multicast_loopback_works() -> bool:
    try:
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("", 0))
        membership = socket.inet_aton("239.255.42.99") + socket.inet_aton("127.0.0.1")
        probe.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        probe.close()
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _multicast_loopback_works(), reason="no multicast on this host's loopback")
def test_multicast_stream() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
        free.bind(("127.0.0.1", 0))
        data_port = free.getsockname()[1]
    with (
        NatNetServer(
            address="127.0.0.1",
            command_port=0,
            data_port=data_port,
            multicast=True,
            multicast_interface="127.0.0.1",
        ) as server,
        NatNetClient(
            "127.0.0.1", server.command_port, multicast=True, local_address="127.0.0.1"
        ) as client,
    ):
        assert client.info.multicast and client.info.data_port == data_port
        server.send(_frame(5, 4.0))
        frame = _receive(client)
        assert frame is not None and frame.frame_number == 5
