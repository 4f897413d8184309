"""How PPO learns: :class:`TrainConfig`, every trainer setting with its check.

Apart from the trainer (:mod:`quadteam.ppo.train`, which imports it) so that
what reads a run's ``config.json`` (evaluation, sweeps, comparisons, the
results page) needs neither the training loop nor optax.
"""

from __future__ import annotations

import dataclasses

from quadteam.checks import NON_NEGATIVE, POSITIVE, between, one_of, require, validate
from quadteam.choices import LAYOUTS

LR_SCHEDULES = ("fixed", "adaptive")
LR_BOUNDS = (1e-5, 1e-2)

_TRAIN_RULES = {
    "layout": one_of(LAYOUTS),
    "num_envs": POSITIVE,
    "unroll_length": POSITIVE,
    "num_minibatches": POSITIVE,
    "num_epochs": POSITIVE,
    "num_iterations": POSITIVE,
    "discount": between(0, 1),
    "gae_lambda": between(0, 1),
    "learning_rate": POSITIVE,
    "learning_rate_schedule": one_of(LR_SCHEDULES),
    "desired_kl": POSITIVE,
    "clip_epsilon": between(0, 1, open=True),
    "vf_coefficient": NON_NEGATIVE,
    "entropy_cost": NON_NEGATIVE,
    "max_grad_norm": POSITIVE,
    "reward_scaling": POSITIVE,
    "curriculum_every": NON_NEGATIVE,
    "value_warmup_iterations": NON_NEGATIVE,
    "value_warmup_learning_rate": NON_NEGATIVE,
    "std_anneal_to": NON_NEGATIVE,
    "std_anneal_start": between(0, 1),
    "std_anneal_end": between(0, 1),
    "seed": NON_NEGATIVE,
    "checkpoint_every": POSITIVE,
    "keep_checkpoints": POSITIVE,
    "log_every": POSITIVE,
}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the policy and value MLPs (Table I)."""

    hidden: tuple[int, ...] = (128, 256, 256)
    """Hidden units per layer (Table I: [128, 256, 256])."""
    init_std: float = 0.5
    """Initial standard deviation of the Gaussian policy (the paper gives none).
    0.5, with the 0.5 rad action scale a 0.25 rad joint-target noise, as in
    legged_gym's ANYmal (0.25 scale x std 1).  At 1.0 the team's entropy kept
    rising and its per-step reward fell below standing still's for the first
    0.7 M env steps on ``straight``; at 0.5 (and no entropy bonus) it beat
    standing still after 2.4 M steps (docs/lab-log.md, "1. Learning: from falling to walking")."""

    def __post_init__(self):
        validate(self, {"hidden": (lambda h: len(h) > 0 and min(h) >= 1,
                                   "needs at least one layer of >= 1 unit"),
                        "init_std": POSITIVE})  # fmt: skip


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How PPO learns.  Defaults are Table I where the paper gives a value."""

    layout: str = "decentralized"
    """How networks map onto agents: decentralized (paper), centralized
    (baseline), shared or pooled; see :data:`quadteam.networks.LAYOUT_REGISTRY`.
    (Named ``policy`` before; ``--policy`` still works, with a notice.)"""
    num_envs: int = 4096
    """Environments stepped in parallel (each holds a team of four)."""
    unroll_length: int = 25
    """Steps per environment per iteration."""
    num_minibatches: int = 4
    """Minibatches per epoch."""
    num_epochs: int = 4
    """Epochs over each rollout (Table I: 4)."""
    num_iterations: int = 500
    """Training iterations."""
    discount: float = 0.996
    """gamma (Table I)."""
    gae_lambda: float = 0.95
    """GAE lambda (Table I)."""
    learning_rate: float = 5e-4
    """Adam step size (Table I); the initial one under the adaptive schedule.
    A fine-tuning phase at a small std should start the adaptive rate low
    (1e-5, its floor: it climbs x1.5 a minibatch while the KL is small): from
    5e-4, with the std reset to 0.1, the first policy update of each of the
    low-noise phases of docs/lab-log.md 2d-2e moved the policy by an approximate
    KL of 0.23-15."""
    learning_rate_schedule: str = "fixed"
    """``fixed`` (Table I) or ``adaptive``: rsl_rl's (legged_gym's) KL rule,
    per minibatch the rate / 1.5 when the approximate KL passes 2 x
    ``desired_kl``, x 1.5 when under half of it, kept in [1e-5, 1e-2]."""
    desired_kl: float = 0.01
    """KL target of the adaptive schedule."""
    clip_epsilon: float = 0.2
    """PPO clip parameter (Table I)."""
    vf_coefficient: float = 0.5
    """Weight of the value loss."""
    entropy_cost: float = 0.0
    """Weight of the entropy bonus (the paper gives none).  0: with brax's
    0.005 the policy's std only grew on ``straight`` (entropy 8.7 -> 9.5 in
    0.5 M env steps) while falls rose; without it the std falls once the
    team learns to walk (docs/lab-log.md, "1. Learning: from falling to walking")."""
    max_grad_norm: float = 1.0
    """Gradient clipping, per parameter tree."""
    reward_scaling: float = 1.0
    """Multiplier of the shared reward inside the loss."""
    normalize_observations: bool = True
    """Running mean/std normalization of observations."""
    network: NetworkConfig = NetworkConfig()
    curriculum_every: int = 200
    """Iterations per zScale level under the fixed curriculum (Section III-C:
    200); 0 keeps the initial level.  Ignored by the adaptive curriculum."""
    value_warmup_iterations: int = 0
    """Iterations at the start in which only the value network learns: the
    policy's updates are held at zero (Adam's moments still follow its
    gradients) and the adaptive rate holds still.  For a
    fine-tuned run (``--init-from``), whose new critic would otherwise steer
    the loaded policy with advantages from a random value function.  It does
    not stop the first update's jump at a large adaptive rate (see
    ``learning_rate``): that one is the step size's."""
    value_warmup_learning_rate: float = 0.0
    """Adam step size of the value network during the warm-up; 0 (the
    default) keeps the shared rate of the moment.  A fine-tuning phase
    that starts the adaptive rate at its 1e-5 floor otherwise leaves the new
    critic all but untouched by the warm-up (docs/lab-log.md, section 2h: the
    explained variance stayed at 0.2 through 10 warm-up iterations).  After
    the warm-up the critic steps at the shared rate again."""
    std_anneal_to: float = 0.0
    """The noise schedule: 0 (the default) leaves the policy's std wholly
    learned.  Otherwise a ceiling on the learned std falls geometrically from
    ``network.init_std`` at ``std_anneal_start`` x ``num_iterations`` to this
    value at ``std_anneal_end`` x ``num_iterations`` and stays there; below
    the ceiling the std is learned as before.  So one run ends acting with
    the low noise it is evaluated at (its mean policy is, within that noise,
    the policy that learned), where a separate low-noise phase restarted
    from ``policy.npz`` with a fresh critic (docs/lab-log.md, sections 2e
    and 2h).  The ceiling moves a little
    each iteration, so no update sees a jump in the policy's noise.  The
    schedule is a fraction of ``num_iterations``: a resume that changes that
    moves the ceiling (the resume says so)."""
    std_anneal_start: float = 0.5
    """Fraction of ``num_iterations`` at which the std's ceiling starts to fall."""
    std_anneal_end: float = 0.9
    """Fraction of ``num_iterations`` at which it reaches ``std_anneal_to``."""
    seed: int = 0
    """Seed of parameters, environments and sampling."""
    checkpoint_every: int = 50
    """Iterations between checkpoints (and one at the end)."""
    keep_checkpoints: int = 3
    """Checkpoints kept; older ones are deleted."""
    log_every: int = 1
    """Iterations between metric records."""
    random_initial_step: bool = True
    """Start each environment's first episode at a random step count in
    [0, episode_length), as legged_gym does (``init_at_random_ep_len``):
    otherwise every environment truncates at the same iteration, and each
    iteration's batch holds one phase of the episode only.  Only the first
    episodes are shortened; the team still starts standing."""

    def __post_init__(self):
        validate(self, _TRAIN_RULES)
        require(
            self.std_anneal_to <= self.network.init_std,
            "std_anneal_to",
            self.std_anneal_to,
            f"must not exceed network.init_std={self.network.init_std} (the ceiling falls "
            "from there)",
        )
        require(
            self.std_anneal_end >= self.std_anneal_start,
            "std_anneal_end",
            self.std_anneal_end,
            f"must not come before std_anneal_start={self.std_anneal_start}",
        )
        samples = self.num_envs * self.unroll_length
        require(
            samples % self.num_minibatches == 0,
            "num_minibatches",
            self.num_minibatches,
            f"must divide num_envs x unroll_length = {samples}",
        )

    @property
    def env_steps_per_iteration(self) -> int:
        return self.num_envs * self.unroll_length
