import pytest

from anyskill.overrides import apply_overrides
from anyskill.tasks.llc_calm import make_config


def test_overrides_set_nested_keys_as_literals():
    _, _, cfg = make_config(num_envs=4, device="cpu")
    kept = apply_overrides(cfg, ["algorithm.learning_rate=1e-4", "actor.hidden_dims=[64, 64]", "logger=wandb"])
    assert cfg["algorithm"]["learning_rate"] == 1e-4 and cfg["actor"]["hidden_dims"] == [64, 64] and cfg["logger"] == "wandb"
    assert kept == ["algorithm.learning_rate=1e-4", "actor.hidden_dims=[64, 64]", "logger=wandb"]


@pytest.mark.parametrize("item, message", [("algorithm.lr=1", "no such key"), ("nope.key=1", "not a section"),
                                           ("learning_rate", "KEY=VALUE")])
def test_overrides_refuse_unknown_keys_by_name(item, message):
    _, _, cfg = make_config(num_envs=4, device="cpu")
    with pytest.raises(ValueError, match=message):
        apply_overrides(cfg, [item])


def test_the_fall_head_height_sets_the_head_threshold_only():
    assert make_config(num_envs=4, device="cpu")[0].min_body_height == {"head": 0.15, "torso": 0.15, "pelvis": 0.1}
    strict = make_config(num_envs=4, device="cpu", fall_head_height=0.5)[0]
    assert strict.min_body_height == {"head": 0.5, "torso": 0.15, "pelvis": 0.1}


def test_train_llc_root_velocities_are_the_datas_unless_told_and_a_resumed_run_keeps_its_clips(tmp_path):
    from anyskill.cli import _llc_motion_options

    assert _llc_motion_options(None, None) == {"root_velocity": "data"}  # the clips lifted by default
    assert _llc_motion_options("differences", None) == {"root_velocity": "differences"}
    assert _llc_motion_options(None, {}) == {"ground_clearance": 0.0, "root_velocity": "data"}  # a run from before
    own = {"motion": {"ground_clearance": 0.05, "root_velocity": "differences"}}
    assert _llc_motion_options(None, own) == _llc_motion_options("differences", own) == own["motion"]
    with pytest.raises(SystemExit, match="root_velocity='differences'"):
        _llc_motion_options("data", own, tmp_path / "config.json")


def test_train_llc_falls_at_half_a_metre_unless_told_and_a_resumed_run_keeps_its_rule(tmp_path, capsys):
    import json

    from anyskill.cli import _llc_fall_head_height, _resumed_run_config
    from anyskill.envs import DOWN_HEAD_HEIGHT

    assert _llc_fall_head_height(None, None) == DOWN_HEAD_HEIGHT  # the CLI spells it out to stay import-light
    assert _llc_fall_head_height(0.15, None) == 0.15
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"env": {"min_body_height": {"head": 0.15, "torso": 0.15}}}))
    assert _llc_fall_head_height(None, _resumed_run_config(config), config) == 0.15
    missing = tmp_path / "missing.json"
    assert _llc_fall_head_height(None, _resumed_run_config(missing), missing) == DOWN_HEAD_HEIGHT
    assert _llc_fall_head_height(0.4, _resumed_run_config(config), config) == 0.4
    assert "replaces the 0.15 m" in capsys.readouterr().out
    config.write_text(json.dumps({"env": {}}))
    with pytest.raises(SystemExit, match="min_body_height"):
        _llc_fall_head_height(None, _resumed_run_config(config), config)


def test_train_llc_fall_rule_is_always_unless_told_and_a_resumed_run_keeps_its_own(tmp_path, capsys):
    import json

    from anyskill.cli import _llc_fall_rule_armed, _resumed_run_config
    from anyskill.tasks.llc_calm import make_config

    assert _llc_fall_rule_armed(None, None) is False and _llc_fall_rule_armed("armed", None) is True
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"env": {"min_body_height": {"head": 0.5}}}))  # a run from before the option
    assert _llc_fall_rule_armed(None, _resumed_run_config(config)) is False
    config.write_text(json.dumps({"env": {"fall_rule_armed": True}}))
    assert _llc_fall_rule_armed(None, _resumed_run_config(config)) is True
    assert _llc_fall_rule_armed("always", _resumed_run_config(config)) is False
    assert "replaces the armed rule" in capsys.readouterr().out
    assert make_config(fall_rule_armed=True)[0].fall_rule_armed and not make_config()[0].fall_rule_armed


def test_train_llc_resumed_run_keeps_its_world_count_on_the_same_kind_of_device(tmp_path, capsys):
    import json

    from anyskill.cli import _llc_num_envs, _resumed_run_config

    assert _llc_num_envs(None, "cuda:0", None) == 16384 and _llc_num_envs(None, "cpu", None) == 16
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"env": {"sim": {"num_worlds": 8192, "device": "cuda:0"}}}))
    resumed = _resumed_run_config(config)
    assert _llc_num_envs(None, "cuda:0", resumed, config) == 8192  # went on at the default before session 33
    assert _llc_num_envs(None, "cpu", resumed, config) == 16  # a GPU run's count is not the CPU's
    assert _llc_num_envs(4096, "cuda:0", resumed, config) == 4096
    assert "replaces the 8192 worlds" in capsys.readouterr().out
    config.write_text(json.dumps({"env": {"min_body_height": {"head": 0.5}}}))
    with pytest.raises(SystemExit, match="num_worlds"):
        _llc_num_envs(None, "cuda:0", _resumed_run_config(config), config)


def test_train_llc_resumed_run_keeps_its_own_algorithm_settings():
    """Session 35 changed the defaults (8 minibatches, 2 D updates): a run started before goes on with 4 and 8,
    keys it never recorded take today's defaults, and a --set given on the resume still wins."""
    from anyskill.cli import _llc_recorded_algorithm
    from anyskill.overrides import apply_overrides

    _, _, train_cfg = make_config(num_envs=16, device="cpu")
    assert train_cfg["algorithm"]["num_mini_batches"] == 8 and train_cfg["algorithm"]["discriminator_updates"] == 2
    resumed = {"train": {"algorithm": {"num_mini_batches": 4, "discriminator_updates": 8, "removed_since": 1.0}}}
    _llc_recorded_algorithm(train_cfg, resumed)
    algorithm = train_cfg["algorithm"]
    assert algorithm["num_mini_batches"] == 4 and algorithm["discriminator_updates"] == 8
    assert "removed_since" not in algorithm and algorithm["hard_start_share"] == 0.0  # not recorded: the default
    apply_overrides(train_cfg, ["algorithm.discriminator_updates=3"])
    assert algorithm["discriminator_updates"] == 3
    _, _, fresh = make_config(num_envs=16, device="cpu")
    _llc_recorded_algorithm(fresh, None)  # a new run: the defaults
    assert fresh["algorithm"]["num_mini_batches"] == 8
