"""NatNet 4.1 (Motive 3.1+) over UDP: a server that streams mocap frames, a client that reads them.

What is implemented is what a labelled-marker stream needs, byte for byte as the NatNet SDK
reads it (little endian, every packet: uint16 message id, uint16 payload size):

- NAT_CONNECT (0) → NAT_SERVERINFO (1): server name[256], app version[4], NatNet version[4],
  uint64 high-resolution clock frequency, uint16 data port, uint8 multicast, uint8[4] group.
- NAT_KEEPALIVE (10): registers the sender for unicast frames (no reply).
- NAT_REQUEST_MODELDEF (4) → NAT_MODELDEF (5): one marker set, "ball", with one marker.
- NAT_FRAMEOFDATA (7): frame number; marker sets, legacy markers, rigid bodies, skeletons and
  assets (each a count and a byte size: empty here); labelled markers (id, x y z float32, size,
  int16 flags, float32 residual in m); force plates and devices (empty); the timing suffix:
  timecode, sub-timecode, float64 timestamp (s), uint64 mid-exposure, data-received and transmit
  stamps (high-resolution clock ticks), uint32 precision seconds and fraction, int16 parameters.
- anything else → NAT_UNRECOGNIZED_REQUEST (100).

Ports are Motive's: commands on 1510, frames on 1511 (multicast group 239.255.42.99 by default);
in unicast mode frames go to each client that connected, at the address it connected from (the
SDK reads unicast frames on its command socket). Malformed packets — shorter than their header,
a size field that disagrees with the datagram, an unknown message id — raise `NatNetError`
in `parse_*` and are counted and logged by the server and the client, which keep running.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from tracking.frames import BALL_LABEL, BALL_MARKER_ID, Marker, MocapFrame

logger = logging.getLogger(__name__)

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100
KNOWN_MESSAGES = {
    NAT_CONNECT,
    NAT_SERVERINFO,
    NAT_REQUEST_MODELDEF,
    NAT_MODELDEF,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_UNRECOGNIZED_REQUEST,
}
COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
NATNET_VERSION = (4, 1, 0, 0)
CLOCK_HZ = 10_000_000  # high-resolution clock ticks per second (Motive: QueryPerformanceFrequency)
_HEADER = struct.Struct("<HH")
_MARKER = struct.Struct("<i3ffhf")
_SUFFIX = struct.Struct("<IIdQQQIIh")
_SERVERINFO_TAIL = struct.Struct("<QHB4s")
# A request may carry the SDK's trailing NUL beyond its declared size; nothing more.
_MAX_TRAILING = 4


class NatNetError(ValueError):
    """A packet that is not valid NatNet; the message says what is wrong with it.

    Attributes:
        kind: a short category for counting ('short packet', 'bad size field', ...).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclass(frozen=True)
class ServerInfo:
    """What NAT_SERVERINFO says about a server."""

    name: str
    version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_hz: int
    data_port: int
    multicast: bool
    multicast_group: str


def packet(message_id: int, payload: bytes = b"") -> bytes:
    """A NatNet datagram."""
    return _HEADER.pack(message_id, len(payload)) + payload


def split_packet(data: bytes) -> tuple[int, memoryview]:
    """(message id, payload) of a datagram.

    Raises:
        NatNetError: shorter than the header, a size field the datagram disagrees with, or an
            unknown message id.
    """
    if len(data) < _HEADER.size:
        raise NatNetError("short packet", f"{len(data)} bytes, the header alone is 4")
    message_id, size = _HEADER.unpack_from(data)
    available = len(data) - _HEADER.size
    if size > available or available - size > _MAX_TRAILING:
        raise NatNetError("bad size field", f"says {size} bytes, the datagram carries {available}")
    if message_id not in KNOWN_MESSAGES:
        raise NatNetError("unknown message id", str(message_id))
    return message_id, memoryview(data)[_HEADER.size : _HEADER.size + size]


def connect_request(version: tuple[int, int, int, int] = NATNET_VERSION) -> bytes:
    """NAT_CONNECT as the NatNet SDK sends it: "Ping", padding, the requested version."""
    body = bytearray(270)
    body[:4] = b"Ping"
    body[265:269] = bytes(version)
    return packet(NAT_CONNECT, bytes(body) + b"\0")


def server_info_packet(info: ServerInfo) -> bytes:
    name = info.name.encode()[:255].ljust(256, b"\0")
    tail = _SERVERINFO_TAIL.pack(
        info.clock_hz, info.data_port, int(info.multicast), socket.inet_aton(info.multicast_group)
    )
    return packet(NAT_SERVERINFO, name + bytes(info.version) + bytes(info.natnet_version) + tail)


def parse_server_info(payload: memoryview) -> ServerInfo:
    """A NAT_SERVERINFO payload."""
    if len(payload) < 264 + _SERVERINFO_TAIL.size:
        raise NatNetError("short packet", f"server info of {len(payload)} bytes, need 279")
    name = bytes(payload[:256]).split(b"\0", 1)[0].decode(errors="replace")
    clock, port, multicast, group = _SERVERINFO_TAIL.unpack_from(payload, 264)
    v = payload[256:264]
    return ServerInfo(
        name,
        (v[0], v[1], v[2], v[3]),
        (v[4], v[5], v[6], v[7]),
        clock,
        port,
        bool(multicast),
        socket.inet_ntoa(group),
    )


def model_definition_packet() -> bytes:
    """NAT_MODELDEF: one marker set "ball" with one marker "ball" (4.1: a size per dataset)."""
    description = b"ball\0" + struct.pack("<i", 1) + b"ball\0"
    body = struct.pack("<i", 1) + struct.pack("<ii", 0, len(description)) + description
    return packet(NAT_MODELDEF, body)


def frame_packet(frame: MocapFrame, transmit_time: float) -> bytes:
    """NAT_FRAMEOFDATA for `frame` (labelled markers only), stamped as sent at `transmit_time`."""
    empty_section = struct.pack("<ii", 0, 0)
    markers = b"".join(
        _MARKER.pack(
            m.id,
            *np.asarray(m.position, float).tolist(),
            0.066,  # marker size, m: the ball's diameter
            m.flags,
            m.residual,
        )
        for m in frame.markers
    )
    ticks = round(frame.capture_time * CLOCK_HZ)
    whole = int(frame.capture_time)
    body = b"".join(
        [
            struct.pack("<i", frame.frame_number),
            empty_section * 5,  # marker sets, legacy markers, rigid bodies, skeletons, assets
            struct.pack("<ii", len(frame.markers), len(markers)),
            markers,
            empty_section * 2,  # force plates, devices
            _SUFFIX.pack(
                0,
                0,
                frame.capture_time,
                ticks,
                ticks,
                round(transmit_time * CLOCK_HZ),
                whole,
                int((frame.capture_time - whole) * 2**32) & 0xFFFFFFFF,
                0,
            ),
        ]
    )
    return packet(NAT_FRAMEOFDATA, body)


def parse_frame(payload: memoryview, labels: dict[int, str], received_time: float) -> MocapFrame:
    """A NAT_FRAMEOFDATA payload (NatNet ≥ 4.1) as a `MocapFrame`.

    Args:
        payload: the packet after its header.
        labels: marker id → label; ids not in it get the label "id:<n>" (unknown markers).
        received_time: becomes the frame's delivery time.
    """
    try:
        (frame_number,) = struct.unpack_from("<i", payload, 0)
        offset = 4
        for _ in range(5):  # sections before the labelled markers: skip by their byte size
            _, size = struct.unpack_from("<ii", payload, offset)
            if size < 0:
                raise NatNetError("bad size field", f"negative section size {size}")
            offset += 8 + size
        count, size = struct.unpack_from("<ii", payload, offset)
        offset += 8
        if count < 0 or size != count * _MARKER.size:
            raise NatNetError(
                "bad size field", f"{count} labelled markers cannot take {size} bytes"
            )
        markers = []
        for _ in range(count):
            marker_id, x, y, z, _, flags, residual = _MARKER.unpack_from(payload, offset)
            offset += _MARKER.size
            label = labels.get(marker_id, f"id:{marker_id}")
            markers.append(Marker(marker_id, label, np.array([x, y, z]), residual, flags & 0xFFFF))
        for _ in range(2):  # force plates, devices
            _, size = struct.unpack_from("<ii", payload, offset)
            if size < 0:
                raise NatNetError("bad size field", f"negative section size {size}")
            offset += 8 + size
        suffix = _SUFFIX.unpack_from(payload, offset)
    except struct.error as exc:
        raise NatNetError("truncated frame", str(exc)) from exc
    return MocapFrame(frame_number, suffix[2], tuple(markers), received_time)


class NatNetServer:
    """Streams `MocapFrame`s as a Motive server would.

    Args:
        address: interface to bind the command socket to.
        command_port, data_port: Motive's ports (1510, 1511) by default; 0 picks free ones.
        multicast: send frames to `multicast_group`:data_port instead of each connected client.
        name: the server name reported in NAT_SERVERINFO.
        multicast_interface: the address of the interface multicast frames leave from (Motive's
            "Local Interface"); None lets the OS route them.
    """

    def __init__(
        self,
        address: str = "0.0.0.0",
        command_port: int = COMMAND_PORT,
        data_port: int = DATA_PORT,
        multicast: bool = False,
        multicast_group: str = MULTICAST_GROUP,
        name: str = "gpn-hil emulated Motive",
        multicast_interface: str | None = None,
    ) -> None:
        self.errors: Counter[str] = Counter()
        self.clients: set[tuple[str, int]] = set()
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._command.bind((address, command_port))
        self._command.settimeout(0.2)
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        if multicast_interface is not None:
            self._data.setsockopt(
                socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(multicast_interface)
            )
        self.command_port = self._command.getsockname()[1]
        self.data_port = data_port
        self.info = ServerInfo(
            name, (3, 1, 0, 0), NATNET_VERSION, CLOCK_HZ, data_port, multicast, multicast_group
        )
        self._lock = threading.Lock()
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="natnet-commands", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while self._running:
            try:
                data, sender = self._command.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                message_id, _ = split_packet(data)
            except NatNetError as exc:
                self.errors[exc.kind] += 1
                logger.warning("NatNet server: dropped packet from %s: %s", sender, exc)
                self._command.sendto(packet(NAT_UNRECOGNIZED_REQUEST), sender)
                continue
            if message_id == NAT_CONNECT:
                with self._lock:
                    self.clients.add(sender)
                self._command.sendto(server_info_packet(self.info), sender)
            elif message_id == NAT_KEEPALIVE:
                with self._lock:
                    self.clients.add(sender)
            elif message_id == NAT_REQUEST_MODELDEF:
                self._command.sendto(model_definition_packet(), sender)
            else:
                self._command.sendto(packet(NAT_UNRECOGNIZED_REQUEST), sender)

    def send(self, frame: MocapFrame) -> None:
        """Stream one frame to the multicast group or to every connected client."""
        data = frame_packet(frame, time.time())
        if self.info.multicast:
            self._data.sendto(data, (self.info.multicast_group, self.data_port))
            return
        with self._lock:
            clients = list(self.clients)
        for client in clients:
            self._command.sendto(data, client)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2)
        self._command.close()
        self._data.close()

    def __enter__(self) -> NatNetServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NatNetClient:
    """Reads a NatNet ≥ 4.1 stream (Motive, or `NatNetServer`) into `MocapFrame`s.

    Unicast: connects from one socket and receives frames on it, sending keep-alives. Multicast:
    joins the group on the data port as well.

    Args:
        server: the Motive host.
        command_port: its command port (1510).
        multicast: join the server's multicast group for frames.
        labels: marker id → label (default: the ball is id 1).
        local_address: interface for the multicast membership.
        timeout_s: how long to wait for NAT_SERVERINFO.

    Raises:
        ConnectionError: no answer, or a server older than NatNet 4.1.
    """

    def __init__(
        self,
        server: str,
        command_port: int = COMMAND_PORT,
        multicast: bool = False,
        labels: dict[int, str] | None = None,
        local_address: str = "0.0.0.0",
        timeout_s: float = 2.0,
    ) -> None:
        self.labels = labels or {BALL_MARKER_ID: BALL_LABEL}
        self.errors: Counter[str] = Counter()
        self._server = (server, command_port)
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._command.bind((local_address if not multicast else "0.0.0.0", 0))
        self._command.settimeout(timeout_s)
        self._command.sendto(connect_request(), self._server)
        self.info = self._await_server_info()
        if self.info.natnet_version[:2] < (4, 1):
            raise ConnectionError(
                f"{server} streams NatNet {'.'.join(map(str, self.info.natnet_version))}; this "
                "client reads NatNet 4.1 and later (Motive 3.1+)"
            )
        self._sockets = [self._command]
        if multicast:
            data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            data.bind(("", self.info.data_port))
            membership = socket.inet_aton(self.info.multicast_group) + socket.inet_aton(
                local_address
            )
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            self._sockets.append(data)
        for sock in self._sockets:
            sock.settimeout(0.1)
        self._last_keepalive = time.monotonic()

    def _await_server_info(self) -> ServerInfo:
        deadline = time.monotonic() + (self._command.gettimeout() or 2.0)
        while time.monotonic() < deadline:
            try:
                data, _ = self._command.recvfrom(65536)
                message_id, payload = split_packet(data)
            except TimeoutError:
                break
            except NatNetError as exc:
                self.errors[exc.kind] += 1
                continue
            if message_id == NAT_SERVERINFO:
                return parse_server_info(payload)
        self._command.close()
        raise ConnectionError(f"no NatNet server answered at {self._server[0]}:{self._server[1]}")

    def receive(self) -> MocapFrame | None:
        """The next frame, or None after ~0.1 s without one. Bad packets are counted, logged
        and skipped."""
        if time.monotonic() - self._last_keepalive > 1.0:
            self._command.sendto(packet(NAT_KEEPALIVE), self._server)
            self._last_keepalive = time.monotonic()
        for sock in self._sockets:
            try:
                data, sender = sock.recvfrom(65536)
            except TimeoutError:
                continue
            try:
                message_id, payload = split_packet(data)
                if message_id != NAT_FRAMEOFDATA:
                    continue
                return parse_frame(payload, self.labels, time.time())
            except NatNetError as exc:
                self.errors[exc.kind] += 1
                logger.warning("NatNet client: dropped packet from %s: %s", sender, exc)
        return None

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()

    def __enter__(self) -> NatNetClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
