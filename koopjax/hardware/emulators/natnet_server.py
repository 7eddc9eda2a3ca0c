"""A NatNet 3.1 stream emulator on loopback UDP, fed by whatever runs the physics.

Not jittable: runs a thread and a UDP socket on 127.0.0.1.

It answers CONNECT with SERVERINFO, keeps the sender as a unicast subscriber (refreshed by
KEEPALIVE) and streams FRAMEOFDATA at ``rate_hz`` built from the current :class:`Scene`: the
fingertips as labeled markers (and as the marker set ``"gripper"``), the plate and the object
as rigid bodies, all in world coordinates, metres, as Motive streams them.

Faults for tests: ``drop_probability`` (packet loss, seeded), :meth:`occlude` (markers flagged
occluded, e.g. a burst), :meth:`lose_body` (a rigid body streamed untracked, as when Motive
loses it), :meth:`stall` / :meth:`resume` (no frames at all).

Time: on the wall clock (default) a thread streams the frames. Given a
:class:`~koopjax.hardware.clock.SimulatedClock`, frames are sent by that clock instead, one
every ``1 / rate_hz`` simulated seconds from inside whoever advances it; the thread then only
answers requests (CONNECT, KEEPALIVE, DISCONNECT). A :class:`LockstepClient` reads such a
stream without depending on when the kernel hands a datagram over: its poll returns only once
every frame sent so far is in.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import NamedTuple

import numpy as np

from koopjax.hardware import natnet as N
from koopjax.hardware.clock import SimulatedClock

TIP_MODEL_ID = 1
PLATE_BODY_ID = 1
OBJECT_BODY_ID = 2


def default_tip_ids(n_fingers: int = 3) -> list[int]:
    """Labeled-marker ids the emulator uses: model 1, markers 1..n."""
    return [(TIP_MODEL_ID << 16) | (i + 1) for i in range(n_fingers)]


class Scene(NamedTuple):
    """What the cameras would see.

    Attributes:
      tips_mm: ``(n_fingers, 3)`` tip positions in the plate frame, mm (NaN: not visible).
      plate_pos: ``(3,)`` plate-frame origin in the world, metres.
      plate_quat: ``(4,)`` plate orientation ``(qx, qy, qz, qw)``.
      object_pos: ``(3,)`` object position in the world, metres, or ``None``.
    """

    tips_mm: np.ndarray
    plate_pos: np.ndarray
    plate_quat: np.ndarray
    object_pos: np.ndarray | None = None


class NatNetEmulator:
    """Streams :class:`Scene` snapshots as NatNet 3.1 frames to unicast subscribers.

    Args:
      rate_hz: frame rate (Motive runs 100-240 Hz; tests use less to spare the CPU).
      seed: RNG seed of the packet-loss draw.
      clock: ``None`` (wall clock, frames from a thread) or a
        :class:`~koopjax.hardware.clock.SimulatedClock` that sends the frames as it advances.

    Attributes:
      address: ``("127.0.0.1", command_port)`` to give the client.
      scene: the current :class:`Scene` (assign a new one to move things). A frame is built
        and sent with one scene: an assignment waits for a frame being sent, so once it
        returns every frame built from the old scene has been sent and every later frame
        shows the new one.
      sent, dropped: frames sent and dropped.
      last_sent: frame number of the newest frame sent (0 before the first).
    """

    def __init__(self, *, rate_hz: float = 60.0, seed: int = 0, n_fingers: int = 3,
                 clock: SimulatedClock | None = None):
        self.rate_hz = float(rate_hz)
        self._now = time.monotonic if clock is None else clock.now
        self.tip_ids = np.array(default_tip_ids(n_fingers))
        self._send_lock = threading.Lock()
        self.scene = Scene(np.zeros((n_fingers, 3)), np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.0, 1.0]))
        self.drop_probability = 0.0
        self.sent = self.dropped = self.last_sent = 0
        self._occluded: dict[int, float] = {}  # finger -> clock time the occlusion ends
        self._stalled = False
        self._rng = np.random.default_rng(seed)
        self._lost_bodies: dict[int, float] = {}
        self._subscribers: dict[tuple, float] = {}
        self._frame = 0
        self._t0 = self._now()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.002)
        self.address = self._sock.getsockname()
        self._timer = None if clock is None else clock.every(1.0 / self.rate_hz, self.send_frame)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="natnet-emulator", daemon=True)
        self._thread.start()

    @property
    def scene(self) -> Scene:
        return self._scene

    @scene.setter
    def scene(self, scene: Scene) -> None:
        with self._send_lock:  # not in the middle of a frame built from the previous scene
            self._scene = scene

    # -- faults -----------------------------------------------------------------------------
    def occlude(self, fingers, duration: float = float("inf")) -> None:
        """Marks the markers of ``fingers`` (0-based) occluded for ``duration`` seconds (of its clock)."""
        end = self._now() + duration
        for f in np.atleast_1d(fingers):
            self._occluded[int(f)] = end

    def lose_body(self, body_id: int, duration: float = float("inf")) -> None:
        """Streams rigid body ``body_id`` untracked (its valid flag cleared, as Motive does when
        it loses the body) for ``duration`` seconds of its clock."""
        self._lost_bodies[int(body_id)] = self._now() + duration

    def stall(self) -> None:
        """Stops sending frames (the stream stalls)."""
        self._stalled = True

    def resume(self) -> None:
        self._stalled = False

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    # -- frames -----------------------------------------------------------------------------
    def build_frame(self) -> N.Frame:
        """The frame for the current scene (world coordinates, metres)."""
        scene = self.scene
        now = self._now()
        T = N.pose_matrix(scene.plate_pos, scene.plate_quat)
        tips_m = np.asarray(scene.tips_mm, dtype=float) / 1000.0
        world = tips_m @ T[:3, :3].T + T[:3, 3]
        n = len(world)
        params = np.zeros(n, dtype=np.int64)
        visible = np.all(np.isfinite(world), axis=1)
        for f, end in list(self._occluded.items()):
            if now < end:
                visible[f] = False
            else:
                del self._occluded[f]
        params[~visible] |= N.OCCLUDED
        pos = np.where(visible[:, None], world, 0.0)  # Motive keeps an occluded label at 0,0,0
        labeled = N.LabeledMarkers(self.tip_ids, pos, np.full(n, 0.012), params, np.zeros(n))
        bodies = [N.RigidBody(PLATE_BODY_ID, np.asarray(scene.plate_pos, float),
                              np.asarray(scene.plate_quat, float), 0.0002, True)]
        if scene.object_pos is not None:
            bodies.append(N.RigidBody(OBJECT_BODY_ID, np.asarray(scene.object_pos, float),
                                      np.array([0.0, 0.0, 0.0, 1.0]), 0.0002, True))
        for body_id, end in list(self._lost_bodies.items()):
            if now < end:
                bodies = [b._replace(valid=False) if b.id == body_id else b for b in bodies]
            else:
                del self._lost_bodies[body_id]
        self._frame += 1
        return N.Frame(self._frame, {"gripper": pos}, np.zeros((0, 3)), bodies, [], labeled,
                       timestamp=now - self._t0)

    def send_frame(self) -> None:
        """Sends one frame of the current scene now, to every subscriber (unless stalled or dropped)."""
        if self._stalled or not self._subscribers:
            return
        with self._send_lock:
            packet = N.encode_frame(self.build_frame())
            if self.drop_probability and self._rng.random() < self.drop_probability:
                self.dropped += 1
                return
            for addr in list(self._subscribers):
                try:
                    self._sock.sendto(packet, addr)
                except OSError:
                    self._subscribers.pop(addr, None)
            self.sent += 1
            self.last_sent = self._frame

    def _serve(self) -> None:
        period = 1.0 / self.rate_hz
        next_frame = time.monotonic()
        while not self._stop.is_set():
            try:
                packet, addr = self._sock.recvfrom(65536)
                mid, _ = N.split_packet(packet)
                if mid == N.NAT_CONNECT:
                    self._subscribers[addr] = self._now()
                    with self._send_lock:
                        self._sock.sendto(N.encode_server_info(), addr)
                elif mid == N.NAT_KEEPALIVE:
                    self._subscribers[addr] = self._now()
                elif mid == N.NAT_DISCONNECT:
                    self._subscribers.pop(addr, None)
            except (socket.timeout, BlockingIOError):
                pass
            except Exception:  # noqa: BLE001 - a bad request must not kill the stream
                pass
            if self._timer is not None:
                continue  # the simulated clock sends the frames
            now = time.monotonic()
            if now < next_frame:
                continue
            next_frame = max(next_frame + period, now)
            self.send_frame()


class LockstepClient(N.NatNetClient):
    """A :class:`~koopjax.hardware.natnet.NatNetClient` of a :class:`NatNetEmulator` on a simulated clock.

    Its :meth:`poll` returns only once every frame the emulator has sent is in the socket
    (waiting, on the wall clock, at most ``sync_timeout``), so which frame a sample sees never
    depends on how soon a loaded kernel delivers a loopback datagram.

    Args:
      emulator: the stream's emulator; every other argument as for ``NatNetClient``.
      sync_timeout: wall seconds a poll may wait for frames already sent.

    Not jittable: socket I/O.
    """

    def __init__(self, emulator: NatNetEmulator, *args, sync_timeout: float = 10.0, **kwargs):
        self.emulator = emulator
        self.sync_timeout = float(sync_timeout)
        super().__init__(emulator.address, *args, **kwargs)

    def poll(self, now: float | None = None) -> N.Frame | None:
        frame = super().poll(now)
        deadline = time.monotonic() + self.sync_timeout
        while (self.last_frame_number or 0) < self.emulator.last_sent and time.monotonic() < deadline:
            time.sleep(0.0002)
            frame = super().poll(now)
        return frame
