"""A tiny smoke of the benchmark (the benchmark itself is `make bench`)."""

import pytest

from quadteam import benchmark


# measure_env's code is one for both backends (its split of the time is MuJoCo
# C's alone, and empty under MJX: below); under MJX it would cost one more
# compile of the env step (~30 s of a 2-core machine), which test_runner's
# MJX runs already scan.  measure_physics has a branch of its own per backend.
def test_measure_env_reports_compile_and_throughput(flat_c):
    r = benchmark.measure_env(flat_c.env, batch=2, steps=3, repeats=1)
    assert r["finite"]
    assert r["compile_step_scan_s"] > 0 and r["env_steps_per_s"] > 0
    assert r["physics_steps_per_s"] == pytest.approx(4 * r["env_steps_per_s"])


def test_the_time_split_is_mujoco_cs_alone(flat_c):
    clock = benchmark._physics_clock(flat_c.env)
    assert set(benchmark._time_split(flat_c.env, clock, 1.0)) >= {"physics_s", "jax_s"}
    mjx_like = type("MjxLike", (), {"backend": "mjx", "physics": object()})()
    assert benchmark._physics_clock(mjx_like) == {"seconds": 0.0, "pool_seconds": 0.0}
    assert benchmark._time_split(mjx_like, {}, 1.0) == {}


def test_measure_physics_reports_the_limit(flat):
    r = benchmark.measure_physics(flat.env, batch=2, steps=2, repeats=1)
    assert r["finite"] and r["physics_steps_per_s"] == pytest.approx(4 * r["env_steps_per_s"])


def test_measure_mujoco_c_on_all_cores(rough_c):
    r = benchmark.measure_mujoco_c(rough_c.env, batch=4, steps=2, threads=2)
    assert r["finite"] and r["env_steps_per_s"] > 0 and r["threads"] == 2


# The two training rows on MuJoCo C only: the MJX training iteration is
# compiled and checked by test_runner's MJX runs and test_ppo_train; here
# they cost 4 min of a 2-core CI machine for no other path.
def test_measure_training_of_one_layout(rough_c):
    rough = rough_c
    r = benchmark.measure_training(rough.env, "shared", 4, 2, num_minibatches=2, iterations=1,
                                   hidden=(16,))  # fmt: skip
    assert r["finite"] and r["env_steps_per_s"] > 0 and r["compile_iteration_s"] > 0


def test_brax_stock_ppo_runs_on_the_team_env(rough_c):
    from quadteam.brax_compat import measure_brax_ppo

    rough = rough_c
    r = measure_brax_ppo(rough.env, num_envs=4, unroll_length=2, num_minibatches=2,
                         iterations=4, hidden=(8,))  # fmt: skip
    assert len(r["sps_per_epoch"]) == 3 and r["env_steps_per_s"] > 0


def test_layouts_name_the_training_rows_brax_among_them():
    assert benchmark.training_plan(None, True) == (None, True)
    assert benchmark.training_plan(None, False) == (("decentralized",), False)
    assert benchmark.training_plan(["decentralized", "brax"], True) == (("decentralized",), True)
    assert benchmark.training_plan(["brax"], True) == ((), True)
    assert benchmark.training_plan(["shared"], True) == (("shared",), False)
    assert benchmark.training_plan(["brax"], False) == ((), False)


def test_bad_arguments_are_refused(capsys):
    cases = (
        (["--batch", "0"], "--batch 0"),
        (["--layouts", "ring"], "--layouts ring: unknown"),
        (["--scenario", "straight", "moon"], "scenario='moon' is unknown"),
    )
    for argv, said in cases:
        with pytest.raises(SystemExit):
            benchmark.main(argv)
        assert said in capsys.readouterr().err
