"""GAE, the PPO loss, clipping and normalization, against brax and by hand."""

import jax
import jax.numpy as jp
import numpy as np
import pytest
from brax.training import types as brax_types
from brax.training.agents.ppo import losses as brax_losses
from brax.training.agents.ppo import networks as brax_networks

from quadteam.networks import gaussian_entropy, gaussian_kl, gaussian_log_prob
from quadteam.normalizer import init_stats, normalize, update_stats
from quadteam.ppo import losses
from quadteam.ppo.train import clip_grads

T, B = 9, 5


def _episode_flags(rng):
    done = (rng.uniform(size=(T, B)) < 0.2).astype(np.float32)
    truncation = done * (rng.uniform(size=(T, B)) < 0.5)
    return jp.asarray(truncation), jp.asarray(done * (1 - truncation))


def test_gae_matches_brax_for_every_learner():
    rng = np.random.default_rng(0)
    truncation, termination = _episode_flags(rng)
    rewards = jp.asarray(rng.normal(size=(T, B)), jp.float32)
    values = jp.asarray(rng.normal(size=(T, B, 3)), jp.float32)
    bootstrap = jp.asarray(rng.normal(size=(B, 3)), jp.float32)
    vs, adv = losses.compute_gae(truncation, termination, rewards, values, bootstrap, 0.95, 0.996)
    for g in range(3):
        ref_vs, ref_adv = brax_losses.compute_gae(
            truncation, termination, rewards, values[..., g], bootstrap[:, g], 0.95, 0.996
        )
        np.testing.assert_allclose(vs[..., g], ref_vs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(adv[..., g], ref_adv, rtol=1e-5, atol=1e-5)


def test_gae_by_hand_one_step():
    # One step, no termination: delta = r + gamma V' - V = 1 + 0.5*2 - 1 = 1.
    vs, adv = losses.compute_gae(
        jp.zeros((1, 1)), jp.zeros((1, 1)), jp.ones((1, 1)), jp.ones((1, 1, 1)),
        jp.full((1, 1), 2.0), 0.9, 0.5,
    )  # fmt: skip
    np.testing.assert_allclose(adv, [[[1.0]]])
    np.testing.assert_allclose(vs, [[[2.0]]])


def test_ppo_loss_matches_brax():
    """Same networks' outputs, same data: our loss equals brax's (entropy off).

    brax's policy is a tanh-squashed Gaussian; the squashing's Jacobian is the
    same for the behaviour and the current log-probability of a stored raw
    action, so the PPO ratio is that of the plain Gaussian we use.
    """
    obs_size, act_size = 6, 3
    net = brax_networks.make_ppo_networks(
        obs_size, act_size, preprocess_observations_fn=lambda x, _: x
    )
    rng = np.random.default_rng(1)
    truncation, termination = _episode_flags(rng)

    # One program, not op by op (eagerly the two losses dispatched some hundred
    # small compiles).
    @jax.jit
    def both(key):
        k_pi, k_v, k_old, k_obs, k_act, k_r = jax.random.split(key, 6)
        params = brax_losses.PPONetworkParams(
            policy=net.policy_network.init(k_pi), value=net.value_network.init(k_v)
        )
        old_policy = net.policy_network.init(k_old)
        obs = jax.random.normal(k_obs, (B, T, obs_size))
        next_obs = jax.random.normal(jax.random.fold_in(k_obs, 1), (B, T, obs_size))
        raw_action = jax.random.normal(k_act, (B, T, act_size))
        dist = net.parametric_action_distribution
        normalizer = None  # the identity preprocessor ignores it

        def loc_scale(policy_params):
            logits = net.policy_network.apply(normalizer, policy_params, obs)
            loc, scale = jp.split(logits, 2, axis=-1)
            return loc, (jax.nn.softplus(scale) + dist._min_std) * dist._var_scale

        old_logits = net.policy_network.apply(normalizer, old_policy, obs)
        discount = 1 - termination.T  # brax: [B, T]
        rewards = jax.random.normal(k_r, (B, T))
        data = brax_types.Transition(
            observation=obs, action=jp.tanh(raw_action), reward=rewards, discount=discount,
            next_observation=next_obs,
            extras={
                "state_extras": {"truncation": truncation.T},
                "policy_extras": {
                    "raw_action": raw_action,
                    "log_prob": dist.log_prob(old_logits, raw_action),
                    "distribution_params": old_logits,
                },
            },
        )  # fmt: skip
        from brax.training.acme import running_statistics

        identity = running_statistics.init_state(jax.ShapeDtypeStruct((obs_size,), jp.float32))
        ref, ref_metrics = brax_losses.compute_ppo_loss(
            params, identity, data, jax.random.PRNGKey(3), net, entropy_cost=0.0,
            discounting=0.99, gae_lambda=0.95, clipping_epsilon=0.2, normalize_advantage=True,
        )  # fmt: skip

        # Ours, time-major [T, B, G=1].
        def tb(x):
            return jp.swapaxes(x, 0, 1)

        loc, scale = loc_scale(params.policy)
        old_loc, old_scale = loc_scale(old_policy)
        new_lp = gaussian_log_prob(loc, scale, raw_action)
        old_lp = gaussian_log_prob(old_loc, old_scale, raw_action)
        values = net.value_network.apply(identity, params.value, obs)
        bootstrap = net.value_network.apply(identity, params.value, next_obs[:, -1])
        vs, adv = losses.compute_gae(
            truncation, termination, tb(rewards), tb(values)[..., None], bootstrap[:, None],
            0.95, 0.99,
        )  # fmt: skip
        x = losses.LossInputs(
            log_prob=tb(new_lp).reshape(-1, 1), behaviour_log_prob=tb(old_lp).reshape(-1, 1),
            advantages=adv.reshape(-1, 1), values=tb(values).reshape(-1, 1),
            value_targets=vs.reshape(-1, 1), entropy=jp.zeros((T * B, 1)),
        )  # fmt: skip
        ours, metrics = losses.ppo_loss(x, 0.2, 0.5, 0.0)
        return ours, metrics, ref, ref_metrics

    ours, metrics, ref, ref_metrics = both(jax.random.PRNGKey(0))
    np.testing.assert_allclose(metrics["loss/policy"], ref_metrics["policy_loss"], rtol=1e-4)
    np.testing.assert_allclose(metrics["loss/value"], ref_metrics["v_loss"], rtol=1e-4)
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-6)


def test_loss_is_the_sum_over_learners():
    rng = np.random.default_rng(2)
    fields = {
        f: jp.asarray(rng.normal(size=(32, 3)), jp.float32)
        for f in ("log_prob", "behaviour_log_prob", "advantages", "values", "value_targets",
                  "entropy")
    }  # fmt: skip
    total, _ = losses.ppo_loss(losses.LossInputs(**fields), 0.2, 0.5, 0.01)
    parts = [
        losses.ppo_loss(losses.LossInputs(**{k: v[:, g : g + 1] for k, v in fields.items()}),
                        0.2, 0.5, 0.01)[0]
        for g in range(3)
    ]  # fmt: skip
    np.testing.assert_allclose(total, sum(parts), rtol=1e-5)


def test_gaussian_helpers_by_hand():
    # Standard normal at 0 in 2-D: log p = 2 * (-0.5 log 2pi).
    np.testing.assert_allclose(
        gaussian_log_prob(jp.zeros(2), jp.ones(2), jp.zeros(2)), -np.log(2 * np.pi), rtol=1e-6
    )
    np.testing.assert_allclose(
        gaussian_entropy(jp.ones(1)), 0.5 * np.log(2 * np.pi * np.e), rtol=1e-6
    )
    # KL(N(1, 1) || N(0, 1)) = 0.5.
    np.testing.assert_allclose(gaussian_kl(jp.ones(1), jp.ones(1), jp.zeros(1), jp.ones(1)), 0.5)


def test_clip_grads_per_tree():
    grads = {"w": jp.array([[3.0, 4.0], [0.3, 0.4]])}  # tree norms 5 and 0.5
    clipped, norms = clip_grads(grads, 1.0, per_tree_axis=True)
    np.testing.assert_allclose(norms, [5.0, 0.5], rtol=1e-6)
    np.testing.assert_allclose(clipped["w"], [[0.6, 0.8], [0.3, 0.4]], rtol=1e-5)
    whole, norm = clip_grads(grads, 1.0, per_tree_axis=False)
    np.testing.assert_allclose(norm, np.sqrt(25.25), rtol=1e-6)
    np.testing.assert_allclose(whole["w"], grads["w"] / np.sqrt(25.25), rtol=1e-5)


def test_running_stats_equal_the_whole_batch():
    rng = np.random.default_rng(3)
    chunks = [jp.asarray(rng.normal(2.0, 3.0, size=(n, 2, 5)), jp.float32) for n in (7, 40, 1)]
    stats = init_stats((2, 5))
    for c in chunks:
        stats = update_stats(stats, c)
    whole = np.concatenate([np.asarray(c) for c in chunks])
    np.testing.assert_allclose(stats.mean, whole.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stats.var, whole.var(0), rtol=1e-4)
    z = normalize(stats, jp.asarray(whole))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0.0, atol=1e-4)


@pytest.mark.parametrize("jit", [False, True])
def test_gae_jits(jit):
    fn = jax.jit(losses.compute_gae, static_argnums=(5, 6)) if jit else losses.compute_gae
    rng = np.random.default_rng(4)
    truncation, termination = _episode_flags(rng)
    out = fn(truncation, termination, jp.ones((T, B)), jp.zeros((T, B, 2)), jp.zeros((B, 2)),
             0.95, 0.99)  # fmt: skip
    assert out[0].shape == (T, B, 2)
