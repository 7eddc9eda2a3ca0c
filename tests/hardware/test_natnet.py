"""NatNet 3.x codec (against the `natnet` package as an independent decoder), client and tracker.

The client tests run the emulator on a simulated clock (frames, occlusions, the stall limit);
one test checks the wall-clock stream thread on its own.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from koopjax.errors import HardwareError, SafetyError
from hw_fakes import wait_until
from koopjax.hardware import natnet as N
from koopjax.hardware.clock import SimulatedClock
from koopjax.hardware.emulators.natnet_server import LockstepClient, NatNetEmulator, Scene, default_tip_ids


def _frame(rng, n_lab=3, with_sets=True):
    ids = np.array(default_tip_ids(n_lab))
    pos = rng.normal(size=(n_lab, 3))
    params = np.array([0, N.OCCLUDED, 0x2][:n_lab] + [0] * max(0, n_lab - 3))
    lab = N.LabeledMarkers(ids, pos, np.full(n_lab, 0.01), params, rng.random(n_lab))
    rb = N.RigidBody(1, rng.normal(size=3), Rotation.random(random_state=1).as_quat(), 0.001, True)
    skel = [(4, [N.RigidBody(7, rng.normal(size=3), np.array([0, 0, 0, 1.0]), 0.0, False)])]
    sets = {"gripper": pos, "all": rng.normal(size=(2, 3))} if with_sets else {}
    return N.Frame(42, sets, rng.normal(size=(1, 3)), [rb], skel, lab, 12.5, 7, 3, (11, 22, 33), 2)


def test_roundtrip_encode_decode():
    f = _frame(np.random.default_rng(0))
    mid, payload = N.split_packet(N.encode_frame(f))
    assert mid == N.NAT_FRAMEOFDATA
    g = N.decode_frame(payload)
    assert g.frame_number == 42 and g.timestamp == 12.5 and g.stamps == (11, 22, 33) and g.params == 2
    np.testing.assert_allclose(g.labeled.pos, f.labeled.pos, rtol=1e-6, atol=1e-6)  # float32 on the wire
    np.testing.assert_array_equal(g.labeled.ids, f.labeled.ids)
    np.testing.assert_array_equal(g.labeled.params, f.labeled.params)
    assert list(g.marker_sets) == ["gripper", "all"]
    np.testing.assert_allclose(g.rigid_bodies[0].quat, f.rigid_bodies[0].quat, atol=1e-6)
    assert g.rigid_bodies[0].valid and not g.skeletons[0][1][0].valid


def test_independent_decoder_reads_our_frames():
    natnet = pytest.importorskip("natnet")  # the PyPI client, used here only as an oracle
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.version import Version

    f = _frame(np.random.default_rng(1))
    df = DataFrame.read_from_buffer(PacketBuffer(N.encode_frame(f)[4:]), Version(3, 1))
    assert df.prefix.frame_number == 42 and df.suffix.timestamp == 12.5
    assert df.suffix.stamp_transmit == 33 and df.suffix.tracked_models_changed
    np.testing.assert_allclose([m.pos for m in df.labeled_markers], f.labeled.pos, atol=1e-6)
    assert [m.occluded for m in df.labeled_markers] == [False, True, False]
    assert [m.model_id for m in df.labeled_markers] == [1, 1, 1]
    np.testing.assert_allclose(df.rigid_bodies[0].rot, f.rigid_bodies[0].quat, atol=1e-6)
    assert [ms.model_name for ms in df.marker_sets] == ["gripper", "all"]
    assert df.skeletons[0].rigid_bodies[0].id_num == 7


@settings(max_examples=80, deadline=None)
@given(cut=st.integers(0, 10_000), seed=st.integers(0, 5))
def test_truncated_frames_raise_hardware_error(cut, seed):
    payload = N.encode_frame(_frame(np.random.default_rng(seed)))[4:]
    cut = cut % (len(payload) - 4)  # the trailing end-of-data tag is optional
    with pytest.raises(HardwareError, match="malformed"):
        N.decode_frame(payload[:cut])


def test_unsupported_version_and_bad_header():
    with pytest.raises(HardwareError, match="3.1"):
        N.decode_frame(b"", (4, 1))
    with pytest.raises(HardwareError, match="header"):
        N.split_packet(N.encode_frame(_frame(np.random.default_rng(0)))[:-3])


def test_tracker_transforms_into_plate_frame_and_masks_occlusion():
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=4)
    p = rng.normal(size=3)
    calib = np.eye(4)
    calib[:3, 3] = [0.01, -0.02, 0.005]  # body -> plate offset, metres
    tips_plate_mm = rng.normal(scale=50.0, size=(3, 3))
    world_T_plate = np.eye(4)
    world_T_plate[:3, :3] = R.as_matrix()
    world_T_plate[:3, 3] = p
    world_T_plate = world_T_plate @ calib
    hom = np.c_[tips_plate_mm / 1000.0, np.ones(3)]
    world = (world_T_plate @ hom.T).T[:, :3]
    lab = N.LabeledMarkers(np.array(default_tip_ids()), world, np.ones(3), np.array([0, 0, N.OCCLUDED]), np.zeros(3))
    frame = N.Frame(1, {}, np.zeros((0, 3)), [N.RigidBody(9, p, R.as_quat(), 0.0, True)], [], lab, 0.0)
    tracker = N.TipTracker(default_tip_ids(), plate_body_id=9, calibration=calib)
    tips = tracker.tips(frame).reshape(3, 3)
    np.testing.assert_allclose(tips[:2], tips_plate_mm[:2], atol=1e-9)
    assert np.all(np.isnan(tips[2]))
    lost_body = frame._replace(rigid_bodies=[N.RigidBody(9, p, R.as_quat(), 0.0, False)])
    assert np.all(np.isnan(tracker.tips(lost_body)))


def test_tracker_markerset_form():
    pts = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.2, 0.0]])  # (0,0,0): untracked
    frame = N.Frame(1, {"g": pts}, np.zeros((0, 3)), [], [], N.empty_labeled(), 0.0)
    tips = N.TipTracker(["g:0", "g:1", "g:2"]).tips(frame).reshape(3, 3)
    np.testing.assert_allclose(tips[[0, 2]], [[100.0, 0, 0], [0, 200.0, 0]])
    assert np.all(np.isnan(tips[1]))


def test_a_scene_assigned_while_a_frame_is_sent_waits_for_that_frame():
    # the emulated rig moves the plate by assigning a scene: a frame built from the old scene must
    # not reach the client after the move has returned (it would pass for a frame of the new scene)
    import threading
    import time

    clock = SimulatedClock()
    emu = NatNetEmulator(clock=clock)                 # no time passes: only this test sends frames
    client = LockstepClient(emu, clock=clock.now)
    built = threading.Event()
    build = emu.build_frame

    def slow_build():
        frame = build()
        built.set()
        time.sleep(0.05)                              # the sender is preempted with the old scene
        return frame

    emu.build_frame = slow_build
    sender = threading.Thread(target=emu.send_frame)
    try:
        sender.start()
        assert built.wait(10.0) and emu.sent == 0
        emu.scene = emu.scene._replace(plate_pos=np.array([0.0, 0.0, 0.5]))
        assert emu.sent == 1                          # the assignment waited for the frame in flight
        assert client.latest().rigid_bodies[0].pos[2] == pytest.approx(0.3)   # built from the old scene
        emu.build_frame = build
        emu.send_frame()
        assert client.latest().rigid_bodies[0].pos[2] == pytest.approx(0.5)
    finally:
        sender.join()
        client.close()
        emu.close()


def test_client_stream_loss_occlusion_and_stall():
    # frames, losses, occlusion bursts and the stall limit all run on one simulated clock: the
    # stream sends a frame every 5 ms of it, and nothing happens while it stands still
    clock = SimulatedClock()
    emu = NatNetEmulator(rate_hz=200.0, seed=1, clock=clock)
    emu.scene = Scene(np.array([[10.0, 0, -50], [0, 10, -50], [-10, 0, -50]]), np.array([0.1, 0, 0.3]),
                      np.array([0, 0, 0, 1.0]))
    client = LockstepClient(emu, stall_timeout=0.1, clock=clock.now)
    tracker = N.TipTracker(default_tip_ids(), plate_body_id=1)
    try:
        assert client.poll() is None  # subscribed, but no time has passed: no frame yet
        clock.sleep(0.005)
        assert emu.sent == 1
        np.testing.assert_allclose(tracker.tips(client.latest()).reshape(3, 3), emu.scene.tips_mm, atol=1e-3)
        emu.drop_probability = 0.5
        clock.sleep(0.1)  # 20 frames, each dropped with probability 1/2 (seeded)
        emu.drop_probability = 0.0
        clock.sleep(0.005)  # a frame after the losses closes the last gap
        client.latest()
        assert emu.dropped > 0 and client.stats.lost == emu.dropped
        assert client.stats.received == emu.sent == 22 - emu.dropped
        emu.occlude([1], duration=0.3)
        clock.sleep(0.005)
        tips = tracker.tips(client.latest()).reshape(3, 3)
        assert np.isnan(tips[1]).all() and np.isfinite(tips[[0, 2]]).all()
        clock.sleep(0.29)
        assert np.isnan(tracker.tips(client.latest())).any()  # 0.295 s into a 0.3 s burst
        clock.sleep(0.01)
        assert np.isfinite(tracker.tips(client.latest())).all()  # the burst is over
        emu.stall()
        clock.sleep(0.1)  # exactly the limit since the last frame: not yet a stall
        client.latest()
        clock.sleep(0.001)
        with pytest.raises(SafetyError, match="mocap stream stalled"):
            client.latest()
        emu.resume()
        clock.sleep(0.005)
        client.latest()
    finally:
        client.close()
        emu.close()


def test_frames_queued_while_nobody_polls_do_not_hide_a_stall():
    clock = SimulatedClock()
    emu = NatNetEmulator(rate_hz=100.0, clock=clock)
    client = LockstepClient(emu, stall_timeout=0.05, clock=clock.now)
    try:
        clock.sleep(0.01)
        client.latest()  # the client learns the offset between its clock and the stream's
        clock.sleep(0.2)  # 20 frames wait in the socket, the newest sent at t = 0.21
        emu.stall()
        clock.sleep(0.1)
        with pytest.raises(SafetyError, match=r"for 0\.100 s \(limit 0\.05 s\)"):
            client.latest()  # dated by the stream's own clock, not by when they were drained
    finally:
        client.close()
        emu.close()


def test_wall_clock_stream_reaches_the_client():
    emu = NatNetEmulator(rate_hz=200.0)
    client = N.NatNetClient(emu.address, stall_timeout=5.0)
    try:
        assert wait_until(lambda: client.poll() is not None)
        assert client.latest().frame_number >= 1
    finally:
        client.close()
        emu.close()


def test_the_first_frame_is_waited_for_and_a_stream_that_never_starts_is_named():
    import threading

    emu = NatNetEmulator(rate_hz=200.0)
    emu.stall()  # Motive answers CONNECT but has not sent a frame yet
    client = N.NatNetClient(emu.address, stall_timeout=2.0)
    try:
        threading.Timer(0.1, emu.resume).start()
        assert client.latest().frame_number >= 1  # before: raised "stalled" at once
        emu.stall()
    finally:
        client.close()
    silent = N.NatNetClient(emu.address, stall_timeout=0.2)
    try:
        with pytest.raises(SafetyError, match="no NatNet frame .* since the connection"):
            silent.latest()
    finally:
        silent.close()
        emu.close()


def test_a_loopback_client_and_a_remote_motive_name_mocap_local_host():
    # Motive on another machine, this client left bound to the loopback address (the default)
    with pytest.raises(HardwareError, match="set mocap.local_host to this machine's address"):
        N.NatNetClient(("10.255.255.1", 1510), local=("127.0.0.1", 0), connect_timeout=0.2)


def test_no_server_is_a_clear_error():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that answers nothing
    try:
        with pytest.raises(HardwareError, match="no SERVERINFO"):
            N.NatNetClient(s.getsockname(), connect_timeout=0.2)
    finally:
        s.close()
