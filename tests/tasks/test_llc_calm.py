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
