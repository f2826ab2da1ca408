"""woa_jax.experiment.config: presets, TOML layering, validation messages, resume diffs, budget."""

from __future__ import annotations

import pytest

from woa_jax.experiment import config as C


def test_presets_resolve_and_paper_matches_section_5_2():
    for name in C.PRESET_NAMES:
        cfg = C.resolve(name)
        assert cfg.preset == name
    p = C.resolve("paper")
    assert (p.n_whales, p.n_iterations, p.episodes, p.max_steps) == (8, 10, 2000, 100_000)
    assert (p.val_episodes, p.val_max_steps, p.buffer_size) == (10, 10_000, 100_000)
    assert p.actor_hidden == (300, 300) and p.critic_hidden == (600, 600)
    assert p.total_steps == 0  # the paper's episode budget


def test_default_preset_is_quick():
    assert C.resolve(None).preset == "quick"
    assert C.resolve(None) == C.resolve("quick")


def test_layers_override_in_order(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('n_whales = 5\nspace = "paper"\nactor_hidden = [16, 8]\n[ddpg]\nou_dt = 0.5\n')
    toml = C.load_toml(f)
    cfg = C.resolve("smoke", toml, {"n_whales": 3, "seed": None})
    assert cfg.n_whales == 3  # flag beats TOML
    assert cfg.space == "paper" and cfg.actor_hidden == (16, 8)
    assert cfg.ddpg == {"ou_dt": 0.5}
    assert cfg.n_iterations == C.PRESETS["smoke"]["n_iterations"]  # preset underneath
    assert C.resolve("smoke", {"preset": "paper"}).preset == "paper"  # a layer's preset wins


def test_comma_separated_widths_and_bad_types():
    assert C.resolve("smoke", {"actor_hidden": "8, 4"}).actor_hidden == (8, 4)
    with pytest.raises(C.ConfigError, match="actor_hidden.*comma-separated integers"):
        C.resolve("smoke", {"actor_hidden": "8,x"})
    with pytest.raises(C.ConfigError, match="'n_whales': expected int"):
        C.resolve("smoke", {"n_whales": "many"})
    with pytest.raises(C.ConfigError, match="'n_whales': expected int"):
        C.resolve("smoke", {"n_whales": 2.5})


@pytest.mark.parametrize(
    "changes, pattern",
    [
        ({"preset": "huge"}, r"'preset'.*allowed: smoke, quick, paper"),
        ({"backend": "carla"}, r"'backend'.*allowed: jaxsim, torcs"),
        ({"validate_backend": "x"}, r"'validate_backend'.*allowed: jaxsim, torcs"),
        ({"space": "tiny"}, r"'space'.*allowed: wide, paper"),
        ({"optimizer": "cmaes"}, r"'optimizer'.*allowed: woa, random, pso, tpe"),
        ({"noise": "pink"}, r"'noise'.*allowed: annealed, torcs, lillicrap, none"),
        ({"jax_car": "bicycle"}, r"'jax_car'.*allowed: kinematic, tyre_slip, dynamic"),
        ({"train_track": "monza"}, r"'train_track'.*unknown track 'monza'.*aalborg, alpine-1"),
        ({"val_track": "nope.xml"}, r"'val_track'.*allowed: aalborg, alpine-1"),
        ({"n_whales": 1}, r"'n_whales'.*>= 2"),
        ({"n_iterations": 0}, r"'n_iterations'.*>= 1"),
        ({"episodes": 0}, r"'episodes'.*>= 1"),
        ({"seed": -1}, r"'seed'.*>= 0"),
        ({"critic_hidden": (8, 8, 8)}, r"'critic_hidden'.*two widths"),
        ({"actor_hidden": (0,)}, r"'actor_hidden'.*>= 1"),
        ({"warmup_steps": 10_000, "episodes": 2, "max_steps": 10},
         r"'warmup_steps'.*allowed: warmup_steps < 20"),
        ({"total_steps": 50, "warmup_steps": 60}, r"'warmup_steps'.*< 50"),
        ({"buffer_size": 100}, r"'buffer_size'.*>= 512"),
        ({"checkpoint_every_s": -1.0}, r"'checkpoint_every_s'"),
        ({"lane_group": -2}, r"'lane_group'.*>= -1"),
        ({"lane_group": 2, "backend": "torcs"},
         r"'lane_group'.*allowed: 0 or -1 with backend torcs"),
        ({"bogus": 1}, r"unknown option 'bogus'"),
    ],
)
def test_bad_input_names_option_and_allowed_values(changes, pattern):
    with pytest.raises(C.ConfigError, match=pattern):
        C.resolve("smoke", changes)


def test_track_may_be_an_existing_xml(tmp_path):
    x = tmp_path / "t.xml"
    x.write_text("<params/>")
    assert C.resolve("smoke", {"train_track": str(x)}).train_track == str(x)


def test_toml_errors(tmp_path):
    with pytest.raises(C.ConfigError, match="'config': no such file"):
        C.load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("n_whales = = 3")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load_toml(bad)
    unk = tmp_path / "unk.toml"
    unk.write_text("whalez = 3")
    with pytest.raises(C.ConfigError, match=r"unknown key\(s\) \['whalez'\]"):
        C.load_toml(unk)


def test_toml_round_trip_and_diff(tmp_path):
    cfg = C.resolve("quick", {"seed": 7, "actor_hidden": (32, 16)})
    f = tmp_path / "config.toml"
    f.write_text(C.toml_text(cfg))
    back = C.resolve(None, C.load_toml(f))
    assert back == cfg.replace(run_dir="")
    other = C.resolve("quick", {"seed": 8, "checkpoint_every_s": 1.0, "run_dir": "x"})
    # run_dir / checkpoint interval / progress do not change results: not a difference
    assert C.diff(cfg.to_dict(), other.to_dict()) == ["actor_hidden", "seed"]
    assert C.from_dict(cfg.to_dict()) == cfg


def test_budget_counts():
    cfg = C.resolve("smoke", {"n_whales": 3, "n_iterations": 2, "episodes": 4, "max_steps": 50,
                              "n_seeds": 2, "warmup_steps": 10, "val_episodes": 5,
                              "val_max_steps": 7})
    b = C.budget(cfg)
    assert b["search_trainings"] == 6 and b["final_trainings"] == 4 and b["trainings"] == 10
    assert b["train_env_steps_max"] == 10 * 200
    assert b["updates_max"] == 10 * 190
    assert b["val_env_steps_max"] == 4 * 5 * 7
    steps = C.resolve("smoke", {"total_steps": 300})
    assert C.training_steps_max(steps) == 300


def test_random_start_only_on_jaxsim_and_old_configs_resume():
    with pytest.raises(C.ConfigError, match="'start_speed_kmh': only with backend jaxsim"):
        C.resolve("smoke", {"start_speed_kmh": 150.0, "backend": "torcs"})
    with pytest.raises(C.ConfigError, match="'start_speed_kmh': km/h from 0"):
        C.resolve("smoke", {"start_speed_kmh": 400.0})
    assert C.resolve("smoke", {"start_speed_kmh": 150.0}).start_speed_kmh == 150.0
    with pytest.raises(C.ConfigError, match="'random_start': only with backend jaxsim"):
        C.resolve("smoke", {"random_start": True, "backend": "torcs"})
    with pytest.raises(C.ConfigError, match="'val_random_start'"):
        C.resolve("smoke", {"val_random_start": True, "validate_backend": "torcs"})
    cfg = C.resolve("smoke")
    old = {k: v for k, v in cfg.to_dict().items() if k != "val_random_start"}
    assert C.diff(old, cfg.to_dict()) == []  # written before the option existed: default
    assert C.diff(old, cfg.replace(val_random_start=True).to_dict()) == ["val_random_start"]


def test_lane_group_resolution():
    import jax

    from woa_jax.experiment import runtime
    from woa_jax.experiment import training as E

    raw = C.resolve("smoke")
    assert raw.lane_group == 0  # auto, until the root resolves it
    with pytest.raises(ValueError, match="runtime.resolve"):
        E.lane_group(raw)  # nothing below the root asks JAX for its platform
    cpu = runtime.resolve(raw)
    assert cpu.platform == jax.default_backend()
    assert cpu.lane_group == (1 if jax.default_backend() == "cpu" else -1)  # stored resolved
    assert E.lane_group(cpu) == (1 if jax.default_backend() == "cpu" else None)
    assert runtime.resolve(cpu) == cpu  # idempotent
    assert runtime.resolve(C.resolve("smoke", {"backend": "torcs"})).lane_group == -1
    assert E.lane_group(cpu.replace(lane_group=3)) == 3
    assert E.ddpg_config(cpu.replace(lane_group=3), 64).lane_group == 3
    assert E.lane_group(cpu.replace(lane_group=-1)) is None  # one vmapped batch
    assert E.lane_group(C.resolve("smoke", {"backend": "torcs"})) is None  # one host call
    assert C.diff(cpu.to_dict(), cpu.replace(lane_group=2).to_dict()) == ["lane_group"]
    # a run stored before lane groups existed computed one batch, and resumes so
    old = {k: v for k, v in cpu.to_dict().items() if k != "lane_group"}
    assert C.with_legacy_defaults(old)["lane_group"] == -1
    assert C.diff(old, cpu.replace(lane_group=-1).to_dict()) == []
    assert C.diff(old, cpu.to_dict()) == ["lane_group"]


def test_batch_buckets_resolution():
    from woa_jax.experiment import training as E

    cpu = C.resolve("smoke", {"lane_group": 1})
    assert E.ddpg_config(cpu, 512).batch_buckets == tuple(range(32, 513, 32))
    assert E.ddpg_config(cpu.replace(batch_bucket_step=128), 300).batch_buckets == (
        128, 256, 300)
    assert E.ddpg_config(cpu.replace(batch_bucket_step=0), 512).batch_buckets is None
    assert E.ddpg_config(cpu.replace(lane_group=-1), 512).batch_buckets is None  # one batch
    assert E.ddpg_config(C.resolve("smoke", {"backend": "torcs"}), 512).batch_buckets is None
    with pytest.raises(C.ConfigError, match="'batch_bucket_step'"):
        C.resolve("smoke", {"batch_bucket_step": -1})
    # a run stored before buckets existed padded every whale, and resumes so
    old = {k: v for k, v in cpu.to_dict().items() if k != "batch_bucket_step"}
    assert C.with_legacy_defaults(old)["batch_bucket_step"] == 0
    assert C.diff(old, cpu.to_dict()) == ["batch_bucket_step"]


def test_learning_remedy_options_reach_the_ddpg_config():
    from woa_jax.experiment import runtime
    from woa_jax.experiment import training as E

    base = E.ddpg_config(runtime.resolve(C.resolve("smoke")), 64)
    assert base.ou_theta == (0.6, 1.0, 1.0)  # the reference code's, annealed
    assert (base.actor_preact_penalty, base.brake_burst_rate, base.reward_scale) == (0, 0, 1)
    cfg = C.resolve("smoke", {"steer_theta": 0.0, "actor_preact_penalty": 1.0,
                              "brake_burst_rate": 0.01, "reward_scale": 0.1,
                              "target_noise": 0.2, "twin_critics": True, "policy_delay": 2,
                              "n_step": 5, "pedal_head": True})
    d = E.ddpg_config(runtime.resolve(cfg), 64)
    assert (base.target_noise, d.target_noise) == (0.0, 0.2)
    assert (base.twin_critics, base.policy_delay, base.n_step) == (False, 1, 1)
    assert (d.twin_critics, d.policy_delay, d.n_step) == (True, 2, 5)
    assert (base.pedal_head, d.pedal_head, d.actor_outputs) == (False, True, 2)
    assert d.ou_theta == (0.0, 1.0, 1.0) and d.ou_mu == base.ou_mu
    assert (d.actor_preact_penalty, d.brake_burst_rate, d.reward_scale) == (1.0, 0.01, 0.1)
    for bad, match in (({"steer_theta": -0.5}, "'steer_theta'"),
                       ({"reward_scale": 0.0}, "'reward_scale'"),
                       ({"actor_preact_penalty": -1.0}, "'actor_preact_penalty'"),
                       ({"target_noise": -0.1}, "'target_noise'"),
                       ({"policy_delay": 0}, "'policy_delay'"),
                       ({"n_step": 0}, "'n_step'"),
                       ({"brake_burst_rate": 0.1, "noise": "torcs"}, "'brake_burst_rate'")):
        with pytest.raises(C.ConfigError, match=match):
            C.resolve("smoke", bad)
