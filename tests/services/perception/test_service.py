"""The perception service over a real in-process router: wrist in; goals, belief, particles out."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kobo.common.bus import Bus
from kobo.common.keys import EVENT
from kobo.common.messages import GoalBelief, WristPose
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.scenarios.pickplace import LAYOUT
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService

from .synthetic import reach_and_stop

WAYPOINTS = np.array([LAYOUT.position(g) for g in ("A", "D", "B", "C")])


def pose(t: float, x: np.ndarray, subject: str = "alice") -> WristPose:
    return WristPose(subject=subject, stamp_s=t, position_m=(float(x[0]), float(x[1]), float(x[2])))


def handshake(bus: Bus, subject: str, t0: float, x: np.ndarray) -> float:
    """Publish rest samples before ``t0`` until a belief comes back (routes are up)."""
    key = bus.keys.wrist(subject).with_delivery(EVENT)  # a replay that loses nothing
    assert wait_for_subscriber(bus, key)
    beliefs = bus.latest(bus.keys.belief(subject))
    for i in range(100):
        t = t0 - 1.0 + 0.001 * i
        bus.publish(key, pose(t, x, subject))
        if beliefs.wait(0.1) is not None:
            return t
    raise AssertionError("the perception service never answered")


def test_injected_stream_gives_goals_belief_and_predictions(router: str, tmp_path: Path) -> None:
    cfg = PerceptionServiceConfig(state_dir=str(tmp_path), prediction_rate_hz=20.0)
    times, noisy, _ = reach_and_stop(WAYPOINTS, noise_m=0.01, seed=2)
    with running(PerceptionService(cfg), router) as svc, client_bus(router) as bus:
        goals = bus.queue(bus.keys.goals("alice"))
        beliefs = bus.queue(bus.keys.belief("alice"), maxsize=10_000)
        predictions = bus.queue(bus.keys.prediction("alice"), maxsize=10_000)
        handshake(bus, "alice", float(times[0]), noisy[0])
        key = bus.keys.wrist("alice").with_delivery(EVENT)
        last: GoalBelief | None = None
        for t, x in zip(times, noisy, strict=True):
            bus.publish(key, pose(float(t), x))
            while last is None or last.stamp_s < t:  # paced: one frame in flight
                item = beliefs.get(5.0)
                assert item is not None, f"no belief for t={t}"
                last = item[0]
        # bad samples: rejected and counted, no belief for them
        # (one at a time: newest wins would be free to drop a bad frame behind a good one)
        stats = svc.stats()["subjects"]["alice"]
        bad_t = float(times[-1])
        # a NaN never reaches the tracker: the bus refuses it (limits of WristPose)
        bus.publish(key, pose(bad_t + 0.001, np.array([np.nan, 0.0, 0.0])))
        assert wait_until(lambda: svc.bus is not None and svc.bus.stats.malformed[key.key] == 1)
        bus.publish(key, pose(bad_t + 0.002, noisy[-1] + 2.0))
        assert wait_until(lambda: stats.rejected_teleport == 1)
        bus.publish_raw(key, b"\x00not msgpack")
        assert svc.bus is not None
        assert wait_until(lambda: svc.bus is not None and svc.bus.stats.malformed[key.key] == 2)
        assert stats.rejected_nan == 0
        bus.publish(key, pose(bad_t + 0.003, noisy[-1]))
        item = beliefs.get(5.0)
        assert item is not None and item[0].stamp_s == bad_t + 0.003
        assert stats.rejected_stale == 0

        model = None
        while (got := goals.get(1.0)) is not None:
            model = got[0]
        assert model is not None
        means = model.means_m.to_numpy()
        assert means.shape == (4, 3) and model.goal_ids == (0, 1, 2, 3)
        assert np.all(np.linalg.norm(means - WAYPOINTS, axis=1) < 0.02)
        assert model.covariances_m2.to_numpy().shape == (4, 3, 3)
        belief = item[0]
        p = belief.probabilities.to_numpy()
        assert belief.goal_ids == model.goal_ids and abs(p.sum() - 1.0) < 1e-9
        assert belief.at_goal == model.goal_ids[3]  # resting at C at the end

        got_prediction = predictions.get(5.0)
        assert got_prediction is not None
        pred = got_prediction[0]
        particles = pred.particles_m.to_numpy()
        assert particles.shape == (50, 20, 3) and np.all(np.isfinite(particles))
        np.testing.assert_allclose(
            pred.times_s.to_numpy(), pred.stamp_s + 0.05 * np.arange(1, 21), atol=1e-9
        )
        # ~20 Hz on the mocap clock over the stream's duration
        count = 1 + len(predictions)
        duration = float(times[-1] - times[0])
        assert 0.8 * 20 * duration < count < 1.2 * 20 * duration + 2

    # closed: the learned model was persisted; a new service reloads and announces it
    assert (tmp_path / "alice.perception.msgpack").exists()
    with running(PerceptionService(cfg), router), client_bus(router) as bus:
        goals = bus.queue(bus.keys.goals("alice"))
        handshake(bus, "alice", float(times[-1]) + 10.0, noisy[-1])
        got = goals.get(5.0)
        assert got is not None
        np.testing.assert_allclose(got[0].means_m.to_numpy(), means)


def test_bursts_are_dropped_newest_wins_and_counted(router: str, tmp_path: Path) -> None:
    cfg = PerceptionServiceConfig(state_dir=str(tmp_path))
    (tmp_path / "dave.perception.msgpack").write_bytes(b"\x00 not a state")
    (tmp_path / "not a subject.perception.msgpack").write_bytes(b"")
    times, noisy, _ = reach_and_stop(WAYPOINTS[:2], noise_m=0.01, seed=3)
    with running(PerceptionService(cfg), router) as svc, client_bus(router) as bus:
        assert svc.subjects() == ("dave",)  # unusable state: logged, starts afresh
        handshake(bus, "bob", float(times[0]), noisy[0])
        handshake(bus, "carol", float(times[0]), noisy[0])
        before = svc.processed_frames + svc.dropped_frames
        for t, x in zip(times, noisy, strict=True):
            for subject in ("bob", "carol"):
                bus.publish(
                    bus.keys.wrist(subject).with_delivery(EVENT), pose(float(t), x, subject)
                )
        sent = 2 * len(times)
        assert wait_until(lambda: svc.processed_frames + svc.dropped_frames - before == sent)
        assert set(svc.subjects()) == {"bob", "carol", "dave"}
        for subject in ("bob", "carol"):
            tracker_stats = svc.stats()["subjects"][subject]
            assert tracker_stats.rejected == 0  # newest wins never goes back in time
