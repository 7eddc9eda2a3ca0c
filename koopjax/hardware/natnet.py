"""OptiTrack NatNet 3.x: frame codec, a unicast UDP client, and the fingertip tracker.

The codec (:func:`encode_frame`, :func:`decode_frame`, server-info and packet helpers) is pure
Python over bytes; :class:`NatNetClient` does socket I/O (not jittable); :class:`TipTracker`
turns a decoded frame into the 9 tip coordinates of the plant interface.

Why not the ``natnet`` PyPI package: version 0.3.0 (MIT) decodes the same frames but reads
64-bit stamps with the native ``"L"`` format (8 bytes on Linux, 4 on Windows), prints warnings
instead of raising on inconsistent packets, delivers frames through callbacks (from its own
threads or a sync poll that sends a keep-alive on every call), and has no notion of a stalled
stream or of frame loss. The layout below is implemented here instead; the tests use that package,
when installed, as an independent decoder of the frames :func:`encode_frame` writes.

Packet layout implemented (NatNet bitstream 3.0/3.1, little-endian; written from the layout of
the OptiTrack NatNet SDK's sample clients as remembered, not copied, and cross-checked against
the decoder in the ``natnet`` package)::

    header     uint16 message_id, uint16 payload_bytes
    FRAMEOFDATA (message 7) payload:
      int32  frame_number
      int32  n_marker_sets; each: cstring name, int32 n, n x float32[3]
      int32  n_unlabeled;   n x float32[3]                ("other markers", deprecated)
      int32  n_rigid_bodies; each: int32 id, float32[3] pos, float32[4] quat (qx qy qz qw),
             float32 mean_error, int16 params (bit 0: tracking valid)
      int32  n_skeletons;   each: int32 id, int32 n_rb, n_rb x rigid body as above
      int32  n_labeled;     each: int32 id (model_id << 16 | marker_id), float32[3] pos,
             float32 size, int16 params (bit 0 occluded, 1 point-cloud solved,
             2 model solved, 3 has model, 4 unlabeled, 5 active), float32 residual
      int32  n_force_plates; each: int32 id, int32 n_channels, each: int32 n, n x float32
      int32  n_devices;     same layout as force plates
      uint32 timecode, uint32 timecode_sub
      float64 timestamp (s since Motive started)
      uint64 stamp_camera_mid_exposure, uint64 stamp_data_received, uint64 stamp_transmit
      int16  params (bit 0 recording, bit 1 tracked models changed)
      int32  end-of-data tag (0)            (optional on decode)
    SERVERINFO (message 1) payload: char[256] application name, uint8[4] app version,
      uint8[4] NatNet version
    CONNECT (0) / KEEPALIVE (10): payload a NUL-terminated string (may be empty)

Positions are in Motive's length unit (metres by default). Unicast session as implemented
here and by the emulator: the client sends CONNECT to the server's command port from one UDP
socket, the server answers SERVERINFO to that socket and streams FRAMEOFDATA to it; the
client sends KEEPALIVE about once a second.
"""

from __future__ import annotations

import socket
import struct
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

from koopjax.errors import ConfigError, HardwareError, SafetyError

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

SUPPORTED_VERSIONS = ((3, 0), (3, 1))
OCCLUDED = 0x01  # labeled-marker params bit
TRACKING_VALID = 0x01  # rigid-body params bit

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_RB = struct.Struct("<i3f4ffh")
_LM = struct.Struct("<i3ffhf")
_SUFFIX = struct.Struct("<IIdQQQh")


class RigidBody(NamedTuple):
    """A rigid body in a frame: ``pos (3,)`` (Motive units), ``quat (4,)`` as qx, qy, qz, qw."""

    id: int
    pos: np.ndarray
    quat: np.ndarray
    mean_error: float
    valid: bool


class LabeledMarkers(NamedTuple):
    """All labeled markers of a frame as arrays.

    Attributes:
      ids: ``(k,)`` int, ``model_id << 16 | marker_id``.
      pos: ``(k, 3)`` positions, Motive units.
      size: ``(k,)``; params: ``(k,)`` int flags; residual: ``(k,)``.
    """

    ids: np.ndarray
    pos: np.ndarray
    size: np.ndarray
    params: np.ndarray
    residual: np.ndarray


class Frame(NamedTuple):
    """One decoded FRAMEOFDATA.

    Attributes:
      frame_number: Motive's frame counter (gaps mean lost packets).
      marker_sets: ``{name: (k, 3) positions}``.
      unlabeled: ``(k, 3)``.
      rigid_bodies: list of :class:`RigidBody`.
      skeletons: list of ``(id, [RigidBody, ...])``.
      labeled: :class:`LabeledMarkers`.
      timestamp: seconds (Motive clock).
      timecode, timecode_sub, stamps: raw suffix fields (``stamps`` = 3 ints).
      params: frame flags.
    """

    frame_number: int
    marker_sets: dict
    unlabeled: np.ndarray
    rigid_bodies: list
    skeletons: list
    labeled: LabeledMarkers
    timestamp: float
    timecode: int = 0
    timecode_sub: int = 0
    stamps: tuple = (0, 0, 0)
    params: int = 0


def empty_labeled() -> LabeledMarkers:
    return LabeledMarkers(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))


# ----------------------------------------------------------------------------- encoding


def encode_packet(message_id: int, payload: bytes) -> bytes:
    """Header + payload. Raises HardwareError when the payload does not fit a uint16 size."""
    if len(payload) > 0xFFFF:
        raise HardwareError(f"NatNet payload of {len(payload)} bytes exceeds 65535")
    return _HEADER.pack(message_id, len(payload)) + payload


def _encode_rb(rb: RigidBody) -> bytes:
    return _RB.pack(int(rb.id), *map(float, rb.pos), *map(float, rb.quat), float(rb.mean_error),
                    TRACKING_VALID if rb.valid else 0)


def encode_frame(frame: Frame) -> bytes:
    """A full FRAMEOFDATA packet (header included) in the 3.1 layout above."""
    parts = [_I32.pack(frame.frame_number), _I32.pack(len(frame.marker_sets))]
    for name, pos in frame.marker_sets.items():
        pos = np.asarray(pos, dtype="<f4").reshape(-1, 3)
        parts += [name.encode("utf-8") + b"\0", _I32.pack(len(pos)), pos.tobytes()]
    unl = np.asarray(frame.unlabeled, dtype="<f4").reshape(-1, 3)
    parts += [_I32.pack(len(unl)), unl.tobytes(), _I32.pack(len(frame.rigid_bodies))]
    parts += [_encode_rb(rb) for rb in frame.rigid_bodies]
    parts.append(_I32.pack(len(frame.skeletons)))
    for sid, rbs in frame.skeletons:
        parts += [_I32.pack(sid), _I32.pack(len(rbs))] + [_encode_rb(rb) for rb in rbs]
    lm = frame.labeled
    parts.append(_I32.pack(len(lm.ids)))
    for i in range(len(lm.ids)):
        parts.append(_LM.pack(int(lm.ids[i]), *map(float, lm.pos[i]), float(lm.size[i]), int(lm.params[i]),
                              float(lm.residual[i])))
    parts += [_I32.pack(0), _I32.pack(0)]  # no force plates, no devices
    parts.append(_SUFFIX.pack(frame.timecode, frame.timecode_sub, float(frame.timestamp), *frame.stamps,
                              frame.params))
    parts.append(_I32.pack(0))  # end-of-data tag
    return encode_packet(NAT_FRAMEOFDATA, b"".join(parts))


def encode_server_info(name: str = "koopjax NatNet emulator", app_version=(3, 1, 0, 0),
                       natnet_version=(3, 1, 0, 0)) -> bytes:
    """A SERVERINFO packet (header included)."""
    raw = name.encode("utf-8")[:255]
    payload = raw + b"\0" * (256 - len(raw)) + bytes(app_version) + bytes(natnet_version)
    return encode_packet(NAT_SERVERINFO, payload)


# ----------------------------------------------------------------------------- decoding


class _Reader:
    __slots__ = ("buf", "at")

    def __init__(self, buf: bytes, at: int = 0):
        self.buf, self.at = buf, at

    def unpack(self, st: struct.Struct):
        try:
            values = st.unpack_from(self.buf, self.at)
        except struct.error:
            raise HardwareError(f"malformed NatNet frame: truncated at byte {self.at} of {len(self.buf)}") from None
        self.at += st.size
        return values

    def count(self, what: str, item_bytes: int) -> int:
        (n,) = self.unpack(_I32)
        if n < 0 or n * item_bytes > len(self.buf) - self.at:
            raise HardwareError(f"malformed NatNet frame: {what} count {n} does not fit the packet")
        return n

    def floats(self, n: int) -> np.ndarray:
        end = self.at + 4 * n
        if end > len(self.buf):
            raise HardwareError(f"malformed NatNet frame: truncated at byte {self.at} of {len(self.buf)}")
        out = np.frombuffer(self.buf, dtype="<f4", count=n, offset=self.at).astype(float)
        self.at = end
        return out

    def cstring(self) -> str:
        end = self.buf.find(b"\0", self.at)
        if end < 0:
            raise HardwareError("malformed NatNet frame: unterminated name")
        s = self.buf[self.at:end].decode("utf-8", errors="replace")
        self.at = end + 1
        return s


def _decode_rb(r: _Reader) -> RigidBody:
    v = r.unpack(_RB)
    return RigidBody(v[0], np.array(v[1:4]), np.array(v[4:8]), v[8], bool(v[9] & TRACKING_VALID))


def split_packet(packet: bytes) -> tuple[int, bytes]:
    """Returns ``(message_id, payload)``; raises HardwareError on a short or inconsistent packet."""
    if len(packet) < 4:
        raise HardwareError(f"malformed NatNet packet: {len(packet)} bytes, shorter than the header")
    mid, size = _HEADER.unpack_from(packet, 0)
    if size != len(packet) - 4:
        raise HardwareError(f"malformed NatNet packet: header says {size} payload bytes, got {len(packet) - 4}")
    return mid, packet[4:]


def frame_number(payload: bytes) -> int:
    """The frame number of a FRAMEOFDATA payload, without decoding the rest."""
    return _Reader(payload).unpack(_I32)[0]


def decode_frame(payload: bytes, version: tuple[int, int] = (3, 1)) -> Frame:
    """Decodes a FRAMEOFDATA payload (header stripped) in the 3.x layout.

    Raises:
      HardwareError: truncated or inconsistent packet, or an unsupported version.
    """
    if tuple(version[:2]) not in SUPPORTED_VERSIONS:
        raise HardwareError(f"NatNet version {version} is not supported (supported: {SUPPORTED_VERSIONS}); "
                            "set Motive's streaming bitstream version to 3.1")
    r = _Reader(payload)
    (number,) = r.unpack(_I32)
    marker_sets = {}
    for _ in range(r.count("marker set", 5)):
        name = r.cstring()
        n = r.count("marker", 12)
        marker_sets[name] = r.floats(3 * n).reshape(n, 3)
    n = r.count("unlabeled marker", 12)
    unlabeled = r.floats(3 * n).reshape(n, 3)
    rigid_bodies = [_decode_rb(r) for _ in range(r.count("rigid body", _RB.size))]
    skeletons = []
    for _ in range(r.count("skeleton", 8)):
        (sid,) = r.unpack(_I32)
        skeletons.append((sid, [_decode_rb(r) for _ in range(r.count("skeleton rigid body", _RB.size))]))
    n = r.count("labeled marker", _LM.size)
    if n:
        raw = np.frombuffer(payload, dtype=np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("size", "<f4"),
                                                     ("params", "<i2"), ("res", "<f4")]), count=n, offset=r.at)
        r.at += n * _LM.size
        labeled = LabeledMarkers(raw["id"].astype(np.int64), raw["pos"].astype(float), raw["size"].astype(float),
                                 raw["params"].astype(np.int64), raw["res"].astype(float))
    else:
        labeled = empty_labeled()
    for what in ("force plate", "device"):
        for _ in range(r.count(what, 8)):
            r.unpack(_I32)
            for _ in range(r.count(f"{what} channel", 4)):
                r.floats(r.count(f"{what} sample", 4))
    tc, tcs, ts, s1, s2, s3, params = r.unpack(_SUFFIX)
    return Frame(number, marker_sets, unlabeled, rigid_bodies, skeletons, labeled, ts, tc, tcs, (s1, s2, s3), params)


def decode_server_info(payload: bytes) -> tuple[str, tuple[int, ...], tuple[int, ...]]:
    """``(application name, app version (4,), NatNet version (4,))``."""
    if len(payload) < 264:
        raise HardwareError(f"malformed NatNet SERVERINFO: {len(payload)} bytes, expected at least 264")
    name = payload[:256].split(b"\0", 1)[0].decode("utf-8", errors="replace")
    return name, tuple(payload[256:260]), tuple(payload[260:264])


# ----------------------------------------------------------------------------- client


class StreamStats(NamedTuple):
    """Counters of a :class:`NatNetClient`: frames received, lost (frame-number gaps), malformed."""

    received: int
    lost: int
    malformed: int


class NatNetClient:
    """A unicast NatNet 3.x client that keeps only the newest frame.

    Designed for a 2 Hz loop: no thread; :meth:`poll` drains every datagram waiting in the
    socket (counting frame-number gaps as losses), fully decodes only the newest one, and
    :meth:`latest` raises when the stream has stalled.

    Args:
      server: ``(host, command_port)`` of Motive (the emulator: 127.0.0.1 and its port).
      local: ``(host, port)`` to bind (port 0: any).
      stall_timeout: seconds without a frame after which :meth:`latest` raises.
      connect_timeout: seconds to wait for SERVERINFO.
      keepalive_period: seconds between KEEPALIVE packets.
      clock: zero-argument time function of the stall limit and the keep-alives, seconds
        (``time.monotonic``; the emulated rig passes its simulated clock). The connect wait
        is always wall-clock time (it waits for a packet).

    Not jittable: socket I/O.
    """

    def __init__(self, server: tuple[str, int], *, local: tuple[str, int] = ("127.0.0.1", 0),
                 stall_timeout: float = 0.25, connect_timeout: float = 2.0, keepalive_period: float = 1.0,
                 clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self.server = (str(server[0]), int(server[1]))
        self.stall_timeout = float(stall_timeout)
        self.keepalive_period = float(keepalive_period)
        self.version: tuple[int, int] | None = None
        self.server_name = ""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.bind(tuple(local))
        self._sock.setblocking(False)
        self._frame: Frame | None = None
        self._raw: bytes | None = None
        self._last_rx = None
        self._offset = float("inf")
        self._last_number = None
        self._last_keepalive = 0.0
        self._received = self._lost = self._malformed = 0
        self.connect(connect_timeout)

    def _send(self, message_id: int, text: str = "") -> None:
        try:
            self._sock.sendto(encode_packet(message_id, text.encode("utf-8") + b"\0"), self.server)
        except OSError as err:
            local = self._sock.getsockname()[0]
            hint = (f"; this client is bound to {local}, which cannot reach {self.server[0]}: set mocap.local_host to "
                    "this machine's address on Motive's network" if local.startswith("127.")
                    and not self.server[0].startswith("127.") and self.server[0] != "localhost" else "")
            raise HardwareError(f"NatNet: cannot send to {self.server} ({err}){hint}") from err

    def connect(self, timeout: float) -> None:
        """CONNECT and wait for SERVERINFO; checks the bitstream version.

        Raises:
          HardwareError: no answer within ``timeout``, or an unsupported version.
        """
        deadline = time.monotonic() + timeout
        next_try = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_try:
                self._send(NAT_CONNECT, "Ping")
                next_try = time.monotonic() + 0.2
            try:
                packet = self._sock.recv(65536)
            except BlockingIOError:
                time.sleep(0.002)
                continue
            except OSError as err:  # ICMP port unreachable shows up here on Linux
                if isinstance(err, ConnectionRefusedError):
                    time.sleep(0.02)
                    continue
                raise HardwareError(f"NatNet: receive failed ({err})") from err
            try:
                mid, payload = split_packet(packet)
            except HardwareError:
                continue
            if mid == NAT_SERVERINFO:
                self.server_name, _, nn = decode_server_info(payload)
                self.version = (nn[0], nn[1])
                if self.version not in SUPPORTED_VERSIONS:
                    raise HardwareError(f"NatNet server {self.server} streams bitstream {nn[0]}.{nn[1]}; this "
                                        "client decodes 3.0/3.1: set Motive > Streaming > Bitstream Version to 3.1")
                self._last_rx = self.clock()
                self._last_keepalive = self._last_rx
                return
        raise HardwareError(f"NatNet: no SERVERINFO from {self.server} within {timeout} s; is Motive "
                            "streaming (unicast) and the command port right?")

    def poll(self, now: float | None = None) -> Frame | None:
        """Drains the socket and returns the newest frame seen so far (``None`` if none yet)."""
        now = self.clock() if now is None else now
        if now - self._last_keepalive >= self.keepalive_period:
            self._send(NAT_KEEPALIVE)
            self._last_keepalive = now
        newest = None
        while True:
            try:
                packet = self._sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            except OSError as err:
                raise HardwareError(f"NatNet: receive failed ({err})") from err
            try:
                mid, payload = split_packet(packet)
                if mid != NAT_FRAMEOFDATA:
                    continue
                number = frame_number(payload)
            except HardwareError:
                self._malformed += 1
                continue
            self._received += 1
            if self._last_number is not None and number > self._last_number + 1:
                self._lost += number - self._last_number - 1
            if self._last_number is None or number > self._last_number:
                self._last_number = number
                newest = payload
        if newest is not None:
            try:
                frame = decode_frame(newest, self.version)
            except HardwareError:
                self._malformed += 1
                return self._frame
            # Frames that waited in the socket buffer arrived earlier than this drain: date the
            # newest by Motive's own clock, shifted by the smallest (host - Motive) offset seen,
            # so a stream that stalled while we were not polling is still seen as stalled.
            offset = now - frame.timestamp
            if self._frame is None or frame.timestamp < self._frame.timestamp or offset < self._offset:
                self._offset = offset
            self._frame = frame
            self._last_rx = frame.timestamp + self._offset
        return self._frame

    def latest(self, now: float | None = None) -> Frame:
        """The newest frame, after :meth:`poll`.

        Before the first frame (just after :meth:`connect`, Motive may not have sent one yet) it
        waits for one for up to ``stall_timeout`` seconds of wall-clock time.

        Raises:
          SafetyError: no frame for longer than ``stall_timeout`` (a stalled stream), or no
            frame at all within ``stall_timeout`` of the first call.
        """
        now = self.clock() if now is None else now
        self.poll(now)
        if self._frame is None:
            deadline = time.monotonic() + self.stall_timeout
            while self._frame is None and time.monotonic() < deadline:
                time.sleep(0.002)
                self.poll()
            if self._frame is None:
                raise SafetyError(f"mocap stream: no NatNet frame from {self.server} since the connection "
                                  f"(waited {self.stall_timeout} s); is Motive streaming frames (unicast, "
                                  "Streaming enabled) to this machine?")
            now = self.clock()
        age = now - self._last_rx
        if self._frame is None or age > self.stall_timeout:
            raise SafetyError(f"mocap stream stalled: no NatNet frame from {self.server} for {age:.3f} s "
                              f"(limit {self.stall_timeout} s); check Motive and the network")
        return self._frame

    @property
    def stats(self) -> StreamStats:
        return StreamStats(self._received, self._lost, self._malformed)

    @property
    def last_frame_number(self) -> int | None:
        """Number of the newest frame received so far (``None`` before the first)."""
        return self._last_number

    def close(self) -> None:
        try:
            self._send(NAT_DISCONNECT)
        except HardwareError:
            pass
        self._sock.close()


# ----------------------------------------------------------------------------- tip mapping


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a unit quaternion ``(qx, qy, qz, qw)``."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose_matrix(pos, quat) -> np.ndarray:
    """Homogeneous ``(4, 4)`` transform from a position ``(3,)`` and quaternion ``(4,)``."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quat)
    T[:3, 3] = pos
    return T


class TipTracker:
    """Frame -> fingertip positions in the plate frame, millimetres, NaN when occluded.

    The plate frame is either fixed in the world (``world_T_plate``) or rides on a tracked
    rigid body on the plate: ``world_T_plate = pose(rigid body) @ body_T_plate``, the
    calibration transform measured once (``firmware/README.md`` explains how). The arm moves
    the plate, so the rigid-body form is the one for grasps.

    Args:
      tip_ids: per finger, a labeled-marker id (``model_id << 16 | marker_id``), or a
        ``"markerset_name:index"`` string.
      plate_body_id: rigid-body id on the plate, or ``None`` for a fixed plate frame.
      calibration: ``(4, 4)``: ``body_T_plate`` (with a body) or ``world_T_plate`` (without),
        translation in Motive units.
      length_scale: Motive units -> mm (1000 for metres).
      object_body_id: rigid-body id on the object (for the lift test), or ``None``.
    """

    def __init__(self, tip_ids: Sequence, *, plate_body_id: int | None = None, calibration=None,
                 length_scale: float = 1000.0, object_body_id: int | None = None):
        self.tip_ids = []
        for tid in tip_ids:
            if isinstance(tid, str):
                name, _, idx = tid.rpartition(":")
                if not name or not idx.isdigit():
                    raise ConfigError(f"tip id {tid!r}: use a labeled-marker id (int) or 'markerset:index'")
                self.tip_ids.append((name, int(idx)))
            else:
                self.tip_ids.append(int(tid))
        self.plate_body_id = plate_body_id
        self.calibration = np.eye(4) if calibration is None else np.asarray(calibration, dtype=float)
        if self.calibration.shape != (4, 4):
            raise ConfigError(f"mocap calibration must be a 4x4 matrix, got shape {self.calibration.shape}")
        self.length_scale = float(length_scale)
        self.object_body_id = object_body_id

    def _body(self, frame: Frame, body_id: int) -> RigidBody | None:
        for rb in frame.rigid_bodies:
            if rb.id == body_id:
                return rb if rb.valid and np.all(np.isfinite(rb.pos)) else None
        return None

    def world_T_plate(self, frame: Frame) -> np.ndarray | None:
        """The plate pose in the frame, or ``None`` when its rigid body is not tracked."""
        if self.plate_body_id is None:
            return self.calibration
        rb = self._body(frame, self.plate_body_id)
        return None if rb is None else pose_matrix(rb.pos, rb.quat) @ self.calibration

    def tips(self, frame: Frame) -> np.ndarray:
        """``(3 * n_fingers,)`` tip coordinates ``[x1, y1, z1, ...]`` in mm, plate frame."""
        out = np.full((len(self.tip_ids), 3), np.nan)
        T = self.world_T_plate(frame)
        if T is None:
            return out.reshape(-1)
        lm = frame.labeled
        world = np.full((len(self.tip_ids), 3), np.nan)
        for i, tid in enumerate(self.tip_ids):
            if isinstance(tid, tuple):
                pts = frame.marker_sets.get(tid[0])
                if pts is not None and tid[1] < len(pts) and np.any(pts[tid[1]] != 0.0):
                    world[i] = pts[tid[1]]  # Motive reports an untracked marker-set marker as 0,0,0
            else:
                hit = np.flatnonzero(lm.ids == tid)
                if hit.size and not lm.params[hit[0]] & OCCLUDED:
                    world[i] = lm.pos[hit[0]]
        R, p = T[:3, :3], T[:3, 3]
        out = (world - p) @ R  # R^T (w - p), row-wise
        return (out * self.length_scale).reshape(-1)

    def missing(self, frame: Frame) -> list[str]:
        """What the configuration names that ``frame`` does not carry at all (not: occluded now).

        A tip id absent from the labeled markers (or a marker set / index absent), or a plate
        or object rigid body absent from the frame, is a configuration mistake, not an
        occlusion: the rig's pre-flight refuses to start the pumps on it.

        Returns:
          One message per missing item, naming what the frame has instead (empty: all there).
        """
        problems = []
        ids = {int(i) for i in frame.labeled.ids}
        for i, tid in enumerate(self.tip_ids):
            if isinstance(tid, tuple):
                pts = frame.marker_sets.get(tid[0])
                if pts is None:
                    problems.append(f"tip {i + 1}: marker set {tid[0]!r} is not in the stream (it has "
                                    f"{sorted(frame.marker_sets) or 'none'})")
                elif tid[1] >= len(pts):
                    problems.append(f"tip {i + 1}: marker set {tid[0]!r} has {len(pts)} markers, no index {tid[1]}")
            elif tid not in ids:
                problems.append(f"tip {i + 1}: labeled marker id {tid} is not in the stream (ids seen: "
                                f"{sorted(ids)[:12] or 'none'})")
        bodies = sorted(rb.id for rb in frame.rigid_bodies)
        for what, body in (("plate", self.plate_body_id), ("object", self.object_body_id)):
            if body is not None and body not in bodies:
                problems.append(f"{what} rigid body id {body} is not in the stream (bodies seen: {bodies or 'none'})")
        return problems

    def object_height(self, frame: Frame) -> float:
        """World height (z, mm) of the object body; NaN if not configured or not tracked."""
        if self.object_body_id is None:
            return float("nan")
        rb = self._body(frame, self.object_body_id)
        return float("nan") if rb is None else float(rb.pos[2] * self.length_scale)
