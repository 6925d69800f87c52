import pytest

from cardbot.config import Settings, load_settings
from cardbot.errors import ConfigError


def test_defaults_when_nothing_is_set(tmp_path):
    s = load_settings(environ={"CARDBOT_HOME": str(tmp_path)})
    assert s.camera == "sim" and s.arm == "dry-run"
    assert all(source == "default" for _, _, source in s.items())


def test_layers_file_then_env_then_flags(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('camera = "2"\narm = "sim"\ncard-width-mm = 57\n')
    env = {"CARDBOT_ARM": "dobot", "CARDBOT_VERBOSE": "yes"}
    s = load_settings(cfg, environ=env)
    assert (s.camera, s.arm, s.card_width_mm, s.verbose) == ("2", "dobot", 57.0, True)
    assert s.sources["camera"] == str(cfg) and s.sources["arm"] == "env CARDBOT_ARM"
    s2 = s.with_flags(arm="dry-run", camera=None)
    assert s2.arm == "dry-run" and s2.sources["arm"] == "flag"
    assert s2.camera == "2" and s2.sources["camera"] == str(cfg)


def test_file_in_data_dir_is_found(tmp_path):
    (tmp_path / "cardbot.toml").write_text('port = "/dev/ttyUSB0"\n')
    s = load_settings(environ={"CARDBOT_HOME": str(tmp_path)})
    assert s.port == "/dev/ttyUSB0"


@pytest.mark.parametrize(
    "text, fragment",
    [("camera = ", "not valid TOML"), ('colour = "red"\n', "unknown setting 'colour'"),
     ('frame_width_px = "wide"\n', "not a valid int")],
)
def test_bad_file_says_what_is_wrong(tmp_path, text, fragment):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_settings(cfg, environ={})


def test_bad_env_value_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="CARDBOT_MIN_CONFIDENCE"):
        load_settings(environ={"CARDBOT_HOME": str(tmp_path), "CARDBOT_MIN_CONFIDENCE": "high"})
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(tmp_path / "nope.toml", environ={})


def test_unknown_flag_is_refused():
    with pytest.raises(ConfigError, match="unknown setting"):
        Settings().with_flags(colour="red")


def test_thorough_search_is_on_off_or_auto_by_use(tmp_path, monkeypatch):
    from cardbot.vision.finder import default_finder_path

    auto = load_settings(environ={"CARDBOT_HOME": str(tmp_path)})
    assert auto.thorough_search == "auto"
    assert not auto.thorough_for(single_frame=False)
    # with the finder network installed, single frames need no thorough search either
    assert auto.thorough_for(single_frame=True) == (not default_finder_path().exists())
    monkeypatch.setattr("cardbot.vision.finder.default_finder_path", lambda: tmp_path / "none.pt")
    assert auto.thorough_for(single_frame=True)
    on = load_settings(environ={"CARDBOT_HOME": str(tmp_path), "CARDBOT_THOROUGH_SEARCH": "on"})
    assert on.thorough_for(single_frame=False)
    off = auto.with_flags(thorough_search="off")
    assert not off.thorough_for(single_frame=True) and off.sources["thorough_search"] == "flag"
    with pytest.raises(ConfigError, match="thorough_search = 'sometimes' is not one of auto, on, off"):
        load_settings(environ={"CARDBOT_HOME": str(tmp_path), "CARDBOT_THOROUGH_SEARCH": "sometimes"})
