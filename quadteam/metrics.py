"""Evaluation metrics over saved trajectories: the paper's figures as numbers.

Pure NumPy functions of what :mod:`quadteam.evaluate` writes (``T`` control
steps, ``N`` episodes, ``A`` agents).  Every function takes the ``alive``
mask ``[T, N]`` (1 while the episode runs, 0 from the step it ended on), so
nothing after a fall, when the environment has already reset, is counted.
Times are in seconds; ``dt`` is the control period.

* :func:`settling_time`: the first time after which a signal stays within a
  band of its command (Fig. 4's "stable velocity within 2 seconds", Fig. 5's
  yaw rate "converges within 1 second").
* :func:`window_rms_error`, :func:`window_std`: steady-state tracking error
  and oscillation over a window (seconds 2-4 by default).
* :func:`mean_squared_jerk`, :func:`knee_similarity`: Fig. 8's smoothness and
  how alike the agents' knee trajectories are.
* :func:`fall_times`, :func:`fall_agents`, :func:`fall_rate_interval`: when
  the episodes that ended early ended, which robot fell, and what a count of
  falls in ``N`` episodes says about the fall rate (16 episodes without a
  fall still allow a rate of 21 %).
"""

from __future__ import annotations

import numpy as np

DEFAULT_WINDOW = (2.0, 4.0)


def settling_time(
    signal: np.ndarray,
    target: float | np.ndarray,
    alive: np.ndarray,
    dt: float,
    band: float = 0.1,
    min_band: float = 0.0,
) -> np.ndarray:
    """Seconds until ``signal`` enters, and never again leaves, ``target`` +- band.

    The band is ``max(band * |target|, min_band)``.  Args: ``signal [T, N]``,
    ``target`` scalar or ``[N]``, ``alive [T, N]``.  Returns ``[N]``: the
    settling time; ``inf`` where the signal is outside the band at the last
    step (never settled); ``nan`` where the episode ended early (a fall: the
    question has no answer).
    """
    signal, alive = np.asarray(signal, float), np.asarray(alive) > 0
    target = np.broadcast_to(np.asarray(target, float), signal.shape[1:])
    tol = np.maximum(band * np.abs(target), min_band)
    outside = np.abs(signal - target) > tol  # [T, N]
    T = signal.shape[0]
    out = np.full(signal.shape[1], np.nan)
    for n in range(signal.shape[1]):
        if not alive[:, n].all():
            continue
        bad = np.flatnonzero(outside[:, n])
        if bad.size == 0:
            out[n] = 0.0
        elif bad[-1] == T - 1:
            out[n] = np.inf
        else:
            out[n] = (bad[-1] + 1) * dt
    return out


def _window(T: int, dt: float, window: tuple[float, float]) -> slice:
    lo, hi = window
    if not 0 <= lo < hi:
        raise ValueError(f"window={window} needs 0 <= start < end")
    return slice(int(round(lo / dt)), min(int(round(hi / dt)), T))


def window_rms_error(
    signal: np.ndarray,
    target: float | np.ndarray,
    alive: np.ndarray,
    dt: float,
    window: tuple[float, float] = DEFAULT_WINDOW,
) -> np.ndarray:
    """RMS of ``signal - target`` over ``window`` seconds, alive steps only; ``[N]``.

    ``nan`` for an episode with no alive step in the window.
    """
    signal, alive = np.asarray(signal, float), np.asarray(alive, float)
    w = _window(signal.shape[0], dt, window)
    err = signal[w] - np.broadcast_to(np.asarray(target, float), signal.shape[1:])
    m = alive[w]
    count = m.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt((err**2 * m).sum(axis=0) / count), np.nan)


def window_std(
    signal: np.ndarray, alive: np.ndarray, dt: float, window: tuple[float, float] = DEFAULT_WINDOW
) -> np.ndarray:
    """Standard deviation of ``signal`` over ``window`` seconds, alive steps only; ``[N]``."""
    signal, alive = np.asarray(signal, float), np.asarray(alive, float)
    w = _window(signal.shape[0], dt, window)
    x, m = signal[w], alive[w]
    count = m.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (x * m).sum(axis=0) / count
        var = (((x - mean) ** 2) * m).sum(axis=0) / count
    return np.where(count > 0, np.sqrt(var), np.nan)


def window_mean(
    signal: np.ndarray, alive: np.ndarray, dt: float, window: tuple[float, float] = DEFAULT_WINDOW
) -> np.ndarray:
    """Mean of ``signal`` over ``window`` seconds, alive steps only; ``[N]``."""
    signal, alive = np.asarray(signal, float), np.asarray(alive, float)
    w = _window(signal.shape[0], dt, window)
    count = alive[w].sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (signal[w] * alive[w]).sum(axis=0) / count, np.nan)


def mean_squared_jerk(joint_angles: np.ndarray, alive: np.ndarray, dt: float) -> np.ndarray:
    """Mean over joints and time of the squared third derivative of the joint angles.

    ``joint_angles [T, N, A, J]`` (rad) -> ``[N, A]`` (rad^2 / s^6): the
    smoothness number of Fig. 8, per agent.  The jerk is the third finite
    difference over ``dt^3``, counted where all four samples lie in the
    episode; ``nan`` where fewer than four do.
    """
    q = np.asarray(joint_angles, float)
    a = np.asarray(alive) > 0
    jerk = (q[3:] - 3 * q[2:-1] + 3 * q[1:-2] - q[:-3]) / dt**3  # [T-3, N, A, J]
    valid = (a[3:] & a[2:-1] & a[1:-2] & a[:-3]).astype(float)  # [T-3, N]
    sq = np.mean(jerk**2, axis=-1)  # [T-3, N, A]
    count = valid.sum(axis=0)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (sq * valid[..., None]).sum(axis=0) / count, np.nan)


def knee_similarity(knee_angles: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Mean pairwise correlation of the agents' knee-angle traces; ``[T, N, A]`` -> ``[N]``.

    1 when every agent's knee moves in lockstep (the "centralized training
    effect" Fig. 8 marks), near 0 for independent gaits; alive steps only.
    """
    k = np.asarray(knee_angles, float)
    a = np.asarray(alive) > 0
    out = np.full(k.shape[1], np.nan)
    for n in range(k.shape[1]):
        x = k[a[:, n], n]  # [t, A]
        if x.shape[0] < 3:
            continue
        c = np.corrcoef(x.T)
        iu = np.triu_indices(k.shape[2], 1)
        out[n] = np.nanmean(c[iu])
    return out


def fall_times(alive: np.ndarray, dt: float) -> list[float]:
    """The end times (s) of the episodes that ended before the last step, sorted.

    An episode that ran to the end is not listed.  Row ``t`` is the state
    after ``t + 1`` control steps, so one whose ``alive`` is 0 from row ``t``
    on ended at ``(t + 1) * dt``.
    """
    alive = np.asarray(alive) > 0
    lengths = alive.sum(axis=0)
    return sorted(float(n + 1) * dt for n in lengths[lengths < alive.shape[0]])


def fall_agents(agent_tilt: np.ndarray, alive: np.ndarray) -> list[int | None]:
    """For each episode that ended early, in :func:`fall_times`' order: the agent
    most tilted on its last step (``agent_tilt [T, N, A]``).

    A proxy, not the event's own record: the row an episode ends on already
    shows the reset state, so the one before it is read, where the robot that
    then tips past the limit is normally the most tilted.  A fall by trunk
    height or a dropped payload is attributed the same way; an episode that
    ended on its first step has no row before it (None).
    """
    alive = np.asarray(alive) > 0
    lengths = alive.sum(axis=0)
    ended = np.flatnonzero(lengths < alive.shape[0])
    order = ended[np.argsort(lengths[ended], kind="stable")]
    return [
        int(np.argmax(agent_tilt[lengths[n] - 1, n])) if lengths[n] > 0 else None for n in order
    ]


def masked_mean(x: np.ndarray, mask: np.ndarray) -> float | None:
    """Mean of ``x`` where ``mask`` (same shape) is set; None where it never is
    (0.0 would read "stood still" for a window no episode lived into)."""
    n = float(np.sum(mask))
    return float(np.sum(x * mask) / n) if n > 0 else None


def fall_rate_interval(falls: int, episodes: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided interval for a fall rate of ``falls / episodes``.

    Binomial, each episode an independent trial (drawn starts).  With no
    fall the lower end is 0 and the upper ``1 - (alpha / 2) ** (1 / N)``.
    """
    from scipy.stats import beta

    if not (isinstance(episodes, int | np.integer) and episodes > 0):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not (0 <= falls <= episodes):
        raise ValueError(f"falls must lie in [0, episodes={episodes}], got {falls!r}")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    alpha = 1.0 - confidence
    lo = 0.0 if falls == 0 else float(beta.ppf(alpha / 2, falls, episodes - falls + 1))
    hi = 1.0 if falls == episodes else float(beta.ppf(1 - alpha / 2, falls + 1, episodes - falls))
    return lo, hi


def episode_events(events: dict[str, np.ndarray], episodes: int) -> dict[str, float]:
    """Events (``event/<name>`` counts summed over episodes) per episode."""
    return {k.removeprefix("event/"): float(v) / episodes for k, v in events.items()}
