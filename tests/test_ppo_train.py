"""The trainer: independent trees, learning, layouts, devices, config errors.

Learning is shown on a small cooperative task (tests/toy_env.py) that a CPU
trains in seconds; training the real team is a GPU run.
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
import pytest
from toy_env import PointTeam

from quadteam.networks import NetworkConfig, TeamNetworks
from quadteam.ppo import losses
from quadteam.ppo.train import TrainConfig, make_train

SMALL = TrainConfig(
    num_envs=32, unroll_length=10, num_minibatches=2, num_epochs=4, num_iterations=1,
    network=NetworkConfig(hidden=(32, 32)), learning_rate=3e-3, entropy_cost=0.0,
)  # fmt: skip


@pytest.mark.parametrize(
    "layout, groups", [("decentralized", 4), ("centralized", 1), ("shared", 4), ("pooled", 4)]
)
def test_layouts_share_one_interface(layout, groups):
    nets = TeamNetworks(layout, 4, 196, 12, NetworkConfig(hidden=(8,)))
    params = nets.init(jax.random.PRNGKey(0))
    obs = jp.zeros((5, 4, 196))
    mean, std = nets.policy(params, obs)
    assert mean.shape == std.shape == (5, 4, 12)
    assert nets.value(params, obs).shape == (5, groups)
    kernel = params["policy"]["mlp"]["params"]["Dense_0"]["kernel"]
    expected = {"decentralized": (4, 196, 8), "centralized": (196, 8), "shared": (200, 8),
                "pooled": (196, 8)}  # fmt: skip
    assert kernel.shape == expected[layout]


def test_decentralized_agents_are_independent():
    """A gradient of agent i's loss leaves agent j's parameters unchanged, and
    one update from identical trees makes the agents' trees differ."""
    nets = TeamNetworks("decentralized", 4, 16, 2, NetworkConfig(hidden=(16,)))
    one = jax.tree.map(lambda x: x[0], nets.init(jax.random.PRNGKey(0)))
    params = jax.tree.map(lambda x: jp.stack([x] * 4), one)  # the same tree four times
    rng = np.random.default_rng(0)
    obs = jp.asarray(rng.normal(size=(64, 4, 16)), jp.float32)
    action = jp.asarray(rng.normal(size=(64, 4, 2)), jp.float32)
    adv = jp.asarray(rng.normal(size=(64, 4)), jp.float32)

    def loss_of(params, agent):
        mean, std = nets.policy(params, obs)
        from quadteam.networks import gaussian_log_prob

        lp = gaussian_log_prob(mean, std, action)  # [64, 4]
        x = losses.LossInputs(
            log_prob=lp, behaviour_log_prob=jax.lax.stop_gradient(lp), advantages=adv,
            values=nets.value(params, obs), value_targets=adv, entropy=jp.zeros_like(lp),
        )  # fmt: skip
        mask = jp.zeros(4).at[agent].set(1.0)
        total, _ = losses.ppo_loss(jax.tree.map(lambda v: v * mask, x), 0.2, 0.5, 0.0)
        return total

    # Jitted: eagerly each gradient dispatched some hundred small compiles.
    grads = jax.jit(jax.grad(loss_of), static_argnums=1)(params, 1)
    for leaf in jax.tree.leaves(grads):
        assert float(jp.abs(leaf[1]).sum()) > 0
        for j in (0, 2, 3):
            assert float(jp.abs(leaf[j]).max()) == 0.0
    # The full update: every agent's tree moves its own way.
    full = jax.jit(jax.grad(lambda p: sum(loss_of(p, a) for a in range(4))))(params)
    updated = jax.tree.map(lambda p, g: p - 0.1 * g, params, full)
    kernel = updated["policy"]["mlp"]["params"]["Dense_0"]["kernel"]
    assert float(jp.abs(kernel[0] - kernel[1]).max()) > 1e-4


def _returns(env, cfg, iterations):
    trainer = make_train(env, cfg)
    state = trainer.init(jax.random.PRNGKey(cfg.seed))
    out = []
    for _ in range(iterations):
        state, metrics = trainer.iteration(state)
        out.append(float(metrics["reward/total"]))
    return np.array(out), state


@pytest.mark.parametrize("layout", ["decentralized", "centralized", "shared"])
def test_trainer_raises_the_return_of_a_small_task(layout):
    """Mean reward per step rises by at least 0.3 within 40 iterations.

    It starts near -1.5 (the mean distance of random starts from the targets).
    An iteration covers half an episode, so four-iteration means are compared.
    """
    env = PointTeam()
    rewards, state = _returns(env, dataclasses.replace(SMALL, layout=layout), 40)
    assert np.all(np.isfinite(rewards))
    assert rewards[-4:].mean() - rewards[:4].mean() > 0.3, rewards
    assert int(state.iteration) == 40


def test_decentralized_trees_differ_after_training():
    env = PointTeam()
    _, state = _returns(env, SMALL, 2)
    kernel = state.params["policy"]["mlp"]["params"]["Dense_0"]["kernel"]
    assert kernel.shape[0] == 4
    assert float(jp.abs(kernel[0] - kernel[1]).max()) > 1e-3


@pytest.mark.parametrize(
    "field, value",
    [("num_envs", 0), ("layout", "mixed"), ("discount", 1.5), ("clip_epsilon", 0.0),
     ("learning_rate", -1.0), ("curriculum_every", -1), ("learning_rate_schedule", "cosine"),
     ("desired_kl", 0.0)],
)  # fmt: skip
def test_bad_train_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


@pytest.mark.parametrize("desired_kl, moves", [(1e-9, "down"), (10.0, "up")])
def test_adaptive_learning_rate_follows_the_kl(desired_kl, moves):
    """rsl_rl's rule: a KL far over the target shrinks the rate, far under grows it."""
    cfg = dataclasses.replace(SMALL, learning_rate_schedule="adaptive", desired_kl=desired_kl)
    trainer = make_train(PointTeam(), cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    state, metrics = trainer.iteration(state)
    lr = float(state.opt_state.hyperparams["learning_rate"])
    steps = cfg.num_epochs * cfg.num_minibatches
    # The first minibatch acts with the behaviour policy itself: its KL is 0,
    # which the rule's kl > 0 guard (rsl_rl's) leaves alone; every later one
    # sees the policy it has moved.
    expected = SMALL.learning_rate * 1.5 ** ((steps - 1) * (-1 if moves == "down" else 1))
    np.testing.assert_allclose(lr, np.clip(expected, 1e-5, 1e-2), rtol=1e-5)
    assert np.isfinite(float(metrics["optimizer/learning_rate"]))


def test_adaptive_rule_ignores_a_zero_kl():
    from quadteam.ppo.train import adapt_learning_rate

    lr = jp.float32(1e-3)
    assert float(adapt_learning_rate(lr, jp.float32(0.0), 0.01)) == pytest.approx(1e-3)
    assert float(adapt_learning_rate(lr, jp.float32(1e-4), 0.01)) == pytest.approx(1.5e-3)
    assert float(adapt_learning_rate(lr, jp.float32(0.1), 0.01)) == pytest.approx(1e-3 / 1.5)


def test_fixed_learning_rate_stays():
    trainer = make_train(PointTeam(), SMALL)
    state, _ = trainer.iteration(trainer.init(jax.random.PRNGKey(0)))
    np.testing.assert_allclose(float(state.opt_state.hyperparams["learning_rate"]), 3e-3)


@pytest.mark.parametrize("layout", ["decentralized", "centralized", "shared"])
def test_value_warmup_moves_only_the_critic(layout):
    """During the warm-up the policy and the adaptive rate hold still while the
    value network learns, and Adam's policy moments follow the gradients (so
    the first real step is not inflated by a worn-off bias correction); after
    it the policy moves."""
    cfg = dataclasses.replace(
        SMALL, layout=layout, value_warmup_iterations=2, learning_rate_schedule="adaptive",
        desired_kl=10.0,
    )  # fmt: skip
    trainer = make_train(PointTeam(), cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    policy0 = jax.tree.map(np.asarray, state.params["policy"])
    value0 = jax.tree.map(np.asarray, state.params["value"])
    for _ in range(2):
        state, metrics = trainer.iteration(state)
        jax.tree.map(np.testing.assert_array_equal, state.params["policy"], policy0)
        np.testing.assert_allclose(float(state.opt_state.hyperparams["learning_rate"]), 3e-3)
    adam = state.opt_state.inner_state[0]  # optax.adam: (ScaleByAdamState, ...)
    nu = max(float(jp.abs(x).max()) for x in jax.tree.leaves(adam.nu["policy"]))
    assert nu > 0.0
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - b).max()),
                         state.params["value"], value0)  # fmt: skip
    assert max(jax.tree.leaves(moved)) > 1e-4
    state, _ = trainer.iteration(state)
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - b).max()),
                         state.params["policy"], policy0)  # fmt: skip
    assert max(jax.tree.leaves(moved)) > 1e-4
    assert float(state.opt_state.hyperparams["learning_rate"]) > 3e-3  # KL far under 10


def test_value_warmup_learning_rate_scales_only_the_critics_warmup_steps():
    """With one Adam step an iteration, the warm-up's own rate moves the
    critic by exactly rate / shared rate times the shared rate's step (Adam
    is linear in its rate), leaves the policy held, and the shared rate
    itself untouched; once the warm-up is over the critic's steps are the
    shared rate's again."""
    one_step = dataclasses.replace(
        SMALL, num_minibatches=1, num_epochs=1, value_warmup_iterations=1,
        learning_rate_schedule="adaptive", desired_kl=10.0,
    )  # fmt: skip
    start, moved = {}, {}
    for name, rate in (("shared", 0.0), ("own", 3e-2)):
        cfg = dataclasses.replace(one_step, value_warmup_learning_rate=rate)
        trainer = make_train(PointTeam(), cfg)
        state = trainer.init(jax.random.PRNGKey(0))
        start[name] = jax.tree.map(np.asarray, state.params)
        state, _ = trainer.iteration(state)
        jax.tree.map(np.testing.assert_array_equal, state.params["policy"], start[name]["policy"])
        np.testing.assert_allclose(float(state.opt_state.hyperparams["learning_rate"]), 3e-3)
        moved[name] = jax.tree.map(lambda a, b: np.asarray(a) - b, state.params["value"],
                                   start[name]["value"])  # fmt: skip
        # After the warm-up: the next step of the critic is at most a few
        # shared-rate steps (Adam's step is bounded by about its rate).
        before = jax.tree.map(np.asarray, state.params["value"])
        after, _ = trainer.iteration(state)  # (donates state's buffers)
        step = max(float(np.abs(np.asarray(a) - b).max())
                   for a, b in zip(jax.tree.leaves(after.params["value"]),
                                   jax.tree.leaves(before), strict=True))  # fmt: skip
        assert step < 3 * float(after.opt_state.hyperparams["learning_rate"])
    jax.tree.map(np.testing.assert_array_equal, start["shared"], start["own"])
    big = max(float(np.abs(x).max()) for x in jax.tree.leaves(moved["shared"]))
    assert big > 1e-4
    # (float32 parameters: the differences carry rounding of about 1e-7 per unit)
    jax.tree.map(lambda own, shared: np.testing.assert_allclose(own, 10.0 * shared, rtol=1e-4,
                                                                atol=2e-6),
                 moved["own"], moved["shared"])  # fmt: skip


def test_minibatches_must_divide_the_batch():
    with pytest.raises(ValueError, match="num_minibatches"):
        make_train(PointTeam(), dataclasses.replace(SMALL, num_envs=3, unroll_length=3))


_TWO_DEVICES = """
import json, sys
sys.path.insert(0, "tests")
import jax
from toy_env import PointTeam
from quadteam.networks import NetworkConfig
from quadteam.ppo.train import TrainConfig, make_train
cfg = TrainConfig(num_envs=32, unroll_length=10, num_minibatches=2, num_iterations=1,
                  network=NetworkConfig(hidden=(32, 32)), learning_rate=3e-3)
trainer = make_train(PointTeam(), cfg)
state = trainer.init(jax.random.PRNGKey(0))
for _ in range(3):
    state, m = trainer.iteration(state)
shards = state.env_state.obs.sharding.device_set
print(json.dumps({"devices": jax.device_count(), "env_shards": len(shards),
                  "reward": float(m["reward/total"])}))
"""


def test_data_parallel_over_two_cpu_devices():
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    out = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES], env=env, capture_output=True, text=True,
        cwd=Path(__file__).resolve().parent.parent, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 2 and result["env_shards"] == 2
    assert np.isfinite(result["reward"])


def test_std_ceiling_worked_example():
    """init_std 0.5 -> 0.1 over iterations 500-900 of 1000: geometric, so the
    middle (700) is sqrt(0.5 x 0.1) = 0.2236; none before 500, 0.1 after 900."""
    from quadteam.ppo.train import std_ceiling

    cfg = TrainConfig(num_iterations=1000, std_anneal_to=0.1, std_anneal_start=0.5,
                      std_anneal_end=0.9, network=NetworkConfig(init_std=0.5))  # fmt: skip
    at = {i: float(std_ceiling(jp.int32(i), cfg)) for i in (0, 499, 500, 700, 900, 1000)}
    assert at[0] == at[499] == float("inf")
    assert at[500] == pytest.approx(0.5, rel=1e-6)
    assert at[700] == pytest.approx(0.5**0.5 * 0.1**0.5, rel=1e-5)
    assert at[900] == at[1000] == pytest.approx(0.1, rel=1e-6)
    off = dataclasses.replace(cfg, std_anneal_to=0.0)
    assert float(std_ceiling(jp.int32(950), off)) == float("inf")


def test_noise_schedule_holds_the_acting_std_under_its_ceiling():
    """The std the policy acts with follows the ceiling down, and the trained
    params end at the last ceiling (what policy.npz holds); the schedule off,
    the same iterations leave the std near its start."""
    from quadteam.ppo.train import std_ceiling

    cfg = dataclasses.replace(
        SMALL, num_iterations=6, std_anneal_to=0.05, std_anneal_start=0.0, std_anneal_end=0.5,
        network=NetworkConfig(hidden=(32, 32), init_std=0.5),
    )  # fmt: skip
    trainer = make_train(PointTeam(), cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    seen = []
    for i in range(cfg.num_iterations):
        state, metrics = trainer.iteration(state)
        seen.append(float(metrics["policy/std"]))
        ceiling = float(std_ceiling(jp.int32(i), cfg))
        assert seen[-1] <= ceiling * (1 + 1e-5), (i, seen[-1], ceiling)
        assert float(metrics["policy/std_ceiling"]) == pytest.approx(ceiling, rel=1e-6)
    # Under the ceiling the std is still learned (it may sit a little below).
    assert 0.04 < seen[-1] <= 0.05 * (1 + 1e-5)
    pairs = zip(seen[1:-1], seen[2:], strict=True)
    assert seen[0] > 0.4 and all(b <= a * (1 + 1e-3) for a, b in pairs)
    final_std = np.exp(np.asarray(state.params["policy"]["log_std"]))
    assert final_std.max() <= 0.05 * (1 + 1e-5)
    free = make_train(PointTeam(), dataclasses.replace(cfg, std_anneal_to=0.0))
    s, m = free.iteration(free.init(jax.random.PRNGKey(0)))
    assert float(m["policy/std"]) > 0.4
    assert float(m["policy/std_ceiling"]) > 1e8  # off: no ceiling (inf, logged finite)


@pytest.mark.parametrize(
    "fields", [{"std_anneal_to": -0.1}, {"std_anneal_start": 1.5},
               {"std_anneal_start": 0.8, "std_anneal_end": 0.5}, {"std_anneal_to": 0.9}],
)  # fmt: skip
def test_bad_noise_schedule_names_the_field(fields):
    with pytest.raises(ValueError, match="std_anneal"):
        TrainConfig(**fields)


def test_the_compile_key_clears_only_what_the_iteration_never_reads():
    """runner.compile_iteration reuses a compiled iteration for configs of one
    ``iteration_key``.  Changing a field the key clears leaves the traced
    program the same; the schedule's length is kept where the noise schedule
    reads it, and then changes the program."""
    from quadteam.ppo.train import _HOST_ONLY_FIELDS, iteration_key

    env = PointTeam()
    base = dataclasses.replace(SMALL, num_envs=8, std_anneal_to=0.0)
    state = make_train(env, base).init(jax.random.PRNGKey(0))

    def program(cfg):
        return str(make_train(env, cfg).iteration.trace(state).jaxpr)

    reference = program(base)
    changed = {"seed": 7, "checkpoint_every": 3, "keep_checkpoints": 9, "log_every": 5,
               "random_initial_step": False, "num_iterations": 40,
               "learning_rate": 1e-3}  # fmt: skip
    assert set(changed) == {*_HOST_ONLY_FIELDS, "num_iterations", "learning_rate"}
    for field, value in changed.items():
        cfg = dataclasses.replace(base, **{field: value})
        assert iteration_key(cfg) == iteration_key(base), field
        assert program(cfg) == reference, field
    # The rate is optimizer state under the adaptive schedule too.
    adaptive = dataclasses.replace(base, learning_rate_schedule="adaptive")
    reference = program(adaptive)
    assert program(dataclasses.replace(adaptive, learning_rate=1e-3)) == reference
    annealed = dataclasses.replace(base, std_anneal_to=0.1, num_iterations=10)
    longer = dataclasses.replace(annealed, num_iterations=40)
    assert iteration_key(longer) != iteration_key(annealed)
    assert program(longer) != program(annealed)
    wider = dataclasses.replace(base, network=NetworkConfig(hidden=(16, 16)))
    assert iteration_key(wider) != iteration_key(base)
