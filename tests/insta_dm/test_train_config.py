"""insta-dm train's configuration: its own module (read without the training loop), every default in one place."""

from __future__ import annotations

from fresh_python import python_stdout


def test_predict_does_not_import_the_training_loop():
    code = "import sys, insta_dm.predict, insta_dm.cli; print('insta_dm.train' in sys.modules)"
    assert python_stdout(code).strip() == "False"


def test_help_loads_without_torch():
    code = (
        "import sys; from click.testing import CliRunner; from insta_dm.cli import main; "
        "helps = (['--help'], ['train', '--help'], ['evaluate', 'depth', '--help']); "
        "r = [CliRunner().invoke(main, a) for a in helps]; "
        "print([x.exit_code for x in r], 'torch' in sys.modules)"
    )
    assert python_stdout(code).strip() == "[0, 0, 0] False"


def _command_defaults() -> dict:
    import click

    from insta_dm.cli import train

    ctx = click.Context(train)
    return {p.name: (p, p.get_default(ctx)) for p in train.params}


def test_every_option_of_train_is_a_field_with_the_fields_default():
    import dataclasses

    from insta_dm.config import NOT_OFFERED, OPTION_NAMES, TrainConfig
    from insta_dm.model import LossWeights, ObjectiveConfig

    params = _command_defaults()
    expected = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.name != "objective"}
    expected |= {f"{f.name}_weight": f.default for f in dataclasses.fields(LossWeights)}
    expected |= {
        OPTION_NAMES.get(f.name, f.name): f.default
        for f in dataclasses.fields(ObjectiveConfig)
        if f.name not in ("weights", *NOT_OFFERED)
    }
    assert set(params) - {"help"} == set(expected)
    for name, default in expected.items():
        param, value = params[name]
        if default is dataclasses.MISSING:
            assert param.required, name
        else:
            assert value == default, name
        assert param.help, f"{name} has no help text"


def test_the_objectives_options_land_in_their_fields_by_name(tmp_path):
    from insta_dm.config import TrainConfig, config_from_options

    values = {"data": "d", "output": "o", "geometric_weight": 0.5, "height_weight": 0.3, "instances": False}
    cfg = config_from_options(values | {"upscale": 3, "object_warp": "inverse", "epochs": 7})
    w = cfg.objective.weights
    assert (w.photometric, w.geometric, w.smoothness, w.translation, w.height) == (2.0, 0.5, 0.1, 0.1, 0.3)
    assert not cfg.objective.instances and cfg.objective.upscale == 3 and cfg.objective.object_warp == "inverse"
    assert cfg.epochs == 7 and cfg.batch_size == TrainConfig.__dataclass_fields__["batch_size"].default
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_a_new_field_of_the_config_becomes_an_option(monkeypatch):
    """The options are made from the fields, not typed beside them: a field's default is the option's."""
    import dataclasses

    from insta_dm import config

    fields = {f.name: f for f in dataclasses.fields(config.TrainConfig)}
    monkeypatch.setattr(fields["epochs"], "default", 17)
    assert {o.name: o.default for o in config.train_options()}["epochs"] == 17
