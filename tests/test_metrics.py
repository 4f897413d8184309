"""Evaluation metrics on hand-made trajectories, expected values worked out by hand."""

import numpy as np
import pytest

from quadteam import compare, metrics

DT = 0.01


def test_settling_time_is_when_the_signal_last_leaves_the_band():
    # Episode 0: a ramp to 1.0 reached at step 150 (1.5 s), then holding.
    # The band is 10 % of 1.0: the last step outside it is the one at 0.899..,
    # i.e. step 134 (134/150 = 0.893 < 0.9, 135/150 = 0.9 is inside).
    t = np.arange(400)
    ramp = np.minimum(t / 150, 1.0)
    # Episode 1: settles at once but overshoots to 1.2 at step 300 (3 s): it
    # last leaves the band there, so it settles at 3.01 s.
    late = np.ones(400)
    late[300] = 1.2
    # Episode 2: still outside at the end: never settles.
    never = np.full(400, 0.5)
    # Episode 3: falls at step 200: no answer.
    signal = np.stack([ramp, late, never, np.ones(400)], axis=1)
    alive = np.ones((400, 4))
    alive[200:, 3] = 0
    out = metrics.settling_time(signal, 1.0, alive, DT)
    assert out[0] == pytest.approx(1.35)
    assert out[1] == pytest.approx(3.01)
    assert out[2] == np.inf
    assert np.isnan(out[3])


def test_settling_band_has_a_floor_for_small_targets():
    # Target -0.2 rad/s: 10 % is 0.02; with min_band 0.05 an error of 0.04 is inside.
    signal = np.full((100, 1), -0.24)
    signal[:10] = 0.0
    out = metrics.settling_time(signal, -0.2, np.ones((100, 1)), DT, min_band=0.05)
    assert out[0] == pytest.approx(0.10)
    assert metrics.settling_time(signal, -0.2, np.ones((100, 1)), DT)[0] == np.inf


def test_window_error_std_and_mean_use_alive_steps_of_the_window():
    # Seconds 2-4 are steps 200..399.  Episode 0 alternates 0.9 / 1.1 there:
    # error RMS vs 1.0 is 0.1, std 0.1, mean 1.0.  Episode 1 is constant 0.8
    # until it falls at step 300, then garbage: RMS 0.2, std 0, mean 0.8.
    s = np.zeros((400, 2))
    s[200:, 0] = np.where(np.arange(200) % 2, 1.1, 0.9)
    s[:, 1] = 0.8
    s[300:, 1] = 99.0
    alive = np.ones((400, 2))
    alive[300:, 1] = 0
    np.testing.assert_allclose(metrics.window_rms_error(s, 1.0, alive, DT), [0.1, 0.2], atol=1e-9)
    np.testing.assert_allclose(metrics.window_std(s, alive, DT), [0.1, 0.0], atol=1e-9)
    np.testing.assert_allclose(metrics.window_mean(s, alive, DT), [1.0, 0.8], atol=1e-9)
    dead = np.zeros((400, 2))
    assert np.isnan(metrics.window_mean(s, dead, DT)).all()
    with pytest.raises(ValueError, match="window"):
        metrics.window_std(s, alive, DT, window=(3.0, 2.0))


def test_mean_squared_jerk_of_a_cubic_and_a_line():
    # q = c t^3 has constant jerk 6c; a straight line has none.  c = 2 rad/s^3.
    t = np.arange(50) * DT
    q = np.zeros((50, 1, 2, 3))
    q[:, 0, 0, :] = (2.0 * t**3)[:, None]
    q[:, 0, 1, :] = (0.5 * t)[:, None]
    out = metrics.mean_squared_jerk(q, np.ones((50, 1)), DT)
    np.testing.assert_allclose(out[0], [144.0, 0.0], rtol=1e-6, atol=1e-6)


def test_jerk_ignores_the_steps_after_an_episode_ends():
    t = np.arange(50) * DT
    q = np.zeros((50, 1, 1, 1))
    q[:, 0, 0, 0] = 0.5 * t
    q[30:] = 5.0  # the reset after a fall: a jump that is not the policy's
    alive = np.ones((50, 1))
    alive[30:] = 0
    assert metrics.mean_squared_jerk(q, alive, DT)[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_knee_similarity_is_one_in_lockstep_and_negative_in_antiphase():
    t = np.arange(200) * DT
    wave = np.sin(2 * np.pi * t)
    lockstep = np.stack([wave] * 4, axis=1)  # [T, A]
    anti = np.stack([wave, -wave, wave, -wave], axis=1)
    knees = np.stack([lockstep, anti], axis=1)  # [T, N=2, A=4]
    out = metrics.knee_similarity(knees, np.ones((200, 2)))
    # Antiphase pairs: (0,1) (0,3) (1,2) (2,3) at -1, (0,2) (1,3) at +1: mean -1/3.
    np.testing.assert_allclose(out, [1.0, -1.0 / 3.0], atol=1e-9)


def test_events_per_episode():
    assert metrics.episode_events({"event/fall": 3.0, "event/payload_drop": 1.0}, 4) == {
        "fall": 0.75,
        "payload_drop": 0.25,
    }


def test_fall_times_are_the_ends_of_the_episodes_that_ended_early():
    alive = np.ones((10, 3))
    alive[4:, 0] = 0  # ended on step 4
    alive[7:, 2] = 0
    # Row t is the state after t + 1 steps: alive 0 from row 4 is an end at 0.05 s.
    assert metrics.fall_times(alive, 0.01) == pytest.approx([0.05, 0.08])
    assert metrics.fall_times(np.ones((10, 2)), 0.01) == []


def test_fall_agents_reads_the_most_tilted_robot_on_the_last_step_before_the_end():
    alive = np.ones((10, 3))
    alive[7:, 0] = 0  # ended on step 7: step 6 is its last
    alive[4:, 2] = 0  # ended on step 4, earlier: listed first
    tilt = np.full((10, 3, 4), 0.1)
    tilt[6, 0, 2] = 0.99
    tilt[7, 0, 1] = 3.0  # the step it ended on shows the reset: not read
    tilt[3, 2, 3] = 0.98
    assert metrics.fall_agents(tilt, alive) == [3, 2]
    assert metrics.fall_agents(tilt, np.ones((10, 3))) == []
    alive[:, 1] = 0  # ended on its first step: no row before it
    assert metrics.fall_agents(tilt, alive) == [None, 3, 2]


def test_tracking_metrics_leave_out_the_reset_pose_of_the_last_row():
    """A truncated episode's last row shows the next episode's start: a jump in
    the joint angles there must not count as jerk, nor its yaw as the gait's."""
    from types import SimpleNamespace

    from quadteam.evaluate import tracking_metrics

    T, N, dt = 400, 2, 0.01
    t = np.arange(T)[:, None, None, None] * dt
    traj = {
        "alive": np.ones((T, N)),
        "forward_speed": np.full((T, N), 0.7),
        "yaw_rate": np.zeros((T, N)),
        "joint_angles": np.broadcast_to(0.1 * np.sin(2 * np.pi * t), (T, N, 4, 12)).copy(),
        "agent_yaw_error": np.full((T, N, 4), 0.5),
    }
    command = SimpleNamespace(forward_speed=(0.75, 0.75), yaw_rate=(0.0, 0.0))
    clean = tracking_metrics(traj, command, dt, (2.0, 4.0))
    traj["joint_angles"][-1] += 0.5  # the reset pose
    traj["agent_yaw_error"][-1] = 0.0
    reset = tracking_metrics(traj, command, dt, (2.0, 4.0))
    assert reset["joint_jerk"] == pytest.approx(clean["joint_jerk"])
    assert reset["agent_yaw_error_per_agent"] == pytest.approx([0.5] * 4)
    assert reset["knee_similarity"] == pytest.approx(clean["knee_similarity"])


def test_fall_rate_interval_is_the_exact_binomial_one():
    # No fall: [0, 1 - (alpha/2)^(1/N)]; all falls: the mirror image.
    lo, hi = metrics.fall_rate_interval(0, 16)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 16))
    lo, hi = metrics.fall_rate_interval(16, 16)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 16))
    # Inside: the ends are where the binomial tail reaches alpha / 2.
    from scipy.stats import binom

    lo, hi = metrics.fall_rate_interval(6, 64)
    assert lo < 6 / 64 < hi
    assert binom.sf(5, 64, lo) == pytest.approx(0.025, rel=1e-6)  # P(X >= 6 | lo)
    assert binom.cdf(6, 64, hi) == pytest.approx(0.025, rel=1e-6)  # P(X <= 6 | hi)
    # More episodes, the same rate: a narrower interval.
    lo4, hi4 = metrics.fall_rate_interval(24, 256)
    assert hi4 - lo4 < hi - lo


@pytest.mark.parametrize(
    "falls,episodes,confidence",
    [(-1, 16, 0.95), (17, 16, 0.95), (0, 0, 0.95), (0, 16, 1.0), (0, 16, 0.0), (0, 16.0, 0.95)],
)
def test_fall_rate_interval_names_bad_input(falls, episodes, confidence):
    with pytest.raises(ValueError, match="falls|episodes|confidence"):
        metrics.fall_rate_interval(falls, episodes, confidence)


def test_layout_summary_aggregates_over_runs_and_apart_over_walking_ones():
    def r(layout, seed, falls, jerk, knee=0.5, speed=0.6, rms=0.1):
        return {"layout": layout, "seed": seed, "env_steps": 100, "falls": falls,
                "joint_jerk": jerk, "knee_similarity": knee, "mean_forward_speed": speed,
                "speed_rms_error": rms}  # fmt: skip

    rows = [r("decentralized", 0, 0, 1.0), r("centralized", 0, 16, 10.0, rms=None),
            r("decentralized", 1, 0, 3.0), r("centralized", 1, 0, 2.0),
            r("decentralized", 2, 4, 8.0)]  # fmt: skip
    s = compare.summarize(rows)
    assert list(s) == ["decentralized", "centralized"]  # in the order first seen
    d, c = s["decentralized"], s["centralized"]
    assert d["runs"] == 3 and d["seeds"] == [0, 1, 2] and d["walking_runs"] == 2
    assert d["joint_jerk"] == {"mean": 4.0, "std": pytest.approx(np.std([1, 3, 8])),
                               "min": 1.0, "max": 8.0, "n": 3}  # fmt: skip
    assert d["joint_jerk_walking"]["mean"] == 2.0 and d["joint_jerk_walking"]["n"] == 2
    assert c["falls"]["mean"] == 8.0 and c["walking_runs"] == 1
    assert c["joint_jerk_walking"] == {"mean": 2.0, "std": 0.0, "min": 2.0, "max": 2.0, "n": 1}
    # A number some runs lack (no window left: every episode fell) is averaged over the rest.
    assert c["speed_rms_error"]["n"] == 1 and c["speed_rms_error"]["mean"] == 0.1
    none = compare.summarize([r("shared", 0, 16, None, knee=None)])["shared"]
    assert none["joint_jerk"] == {"mean": None, "std": None, "min": None, "max": None, "n": 0}


def test_a_fine_tuned_runs_budget_counts_its_sources_back_to_the_first(tmp_path):
    import json

    def run(name, source=None, source_steps=None):
        d = tmp_path / name
        d.mkdir()
        if source is not None:
            record = {"policy": str(tmp_path / source / "policy.npz"),
                      "source_env_steps": source_steps}  # fmt: skip
            (d / "init_from.json").write_text(json.dumps(record))
        return d

    scratch, tuned = run("scratch"), run("tuned", "scratch", 600)
    again = run("again", "tuned", 50)  # tuned's own 50 steps; its source's 600 before them
    assert compare.total_env_steps(scratch, 600) == 600
    assert compare.total_env_steps(tuned, 50) == 650
    assert compare.total_env_steps(again, 7) == 657
    moved = run("moved", "gone", 600)  # the source's directory is not where the record says
    assert compare.total_env_steps(moved, 50) == 650
    unknown = run("unknown", "scratch", None)  # a source older than its iteration record
    assert compare.total_env_steps(unknown, 50) is None
    assert compare.total_env_steps(run("later", "unknown", 50), 5) is None
    (run("broken") / "init_from.json").write_text("{not json")
    assert compare.total_env_steps(tmp_path / "broken", 50) is None
    assert compare.total_env_steps(tuned, None) is None
