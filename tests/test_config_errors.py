"""A bad config is refused with a message that names the file, the key (and line where it can) and what to do."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from fmtvproc import config
from fmtvproc.errors import ConfigError

ROOT = config.configs_root()


def _copy(tmp_path: Path, kind: str, name: str, edit) -> Path:
    text = (ROOT / kind / f"{name}.toml").read_text(encoding="utf-8")
    new = edit(text)
    assert new != text, "the edit did not change the file"
    path = tmp_path / f"{name}.toml"
    path.write_text(new, encoding="utf-8")
    return path


def _error(loader, path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loader(path)
    message = info.value.message()
    assert str(path) in message
    return info.value


def test_missing_key_names_file_and_key(tmp_path):
    path = _copy(tmp_path, "vehicles", "fmtv_m1078_a1r", lambda t: re.sub(r"(?m)^test_mass_kg = .*\n", "", t))
    err = _error(config.load_vehicle, path)
    assert err.key == "mass.test_mass_kg" and "missing key" in err.message()


def test_wrong_value_names_file_key_and_line(tmp_path):
    path = _copy(tmp_path, "vehicles", "fmtv_m1078_a1r",
                 lambda t: t.replace("rolling_radius_m = { value = 0.574", "rolling_radius_m = { value = -0.574"))
    err = _error(config.load_vehicle, path)
    assert err.key == "tire.rolling_radius_m"
    line = path.read_text().splitlines()[err.line - 1]
    assert line.startswith("rolling_radius_m")
    assert f"{path}:{err.line}: key 'tire.rolling_radius_m'" in err.message()


def test_text_where_a_number_belongs(tmp_path):
    path = _copy(tmp_path, "engines", "cat_c7", lambda t: t.replace("inertia_kgm2 = 0.9725", 'inertia_kgm2 = "heavy"'))
    err = _error(config.load_engine, path)
    assert err.key == "spec.inertia_kgm2" and "must be a number" in err.message()


def test_unknown_key_is_refused(tmp_path):
    path = _copy(tmp_path, "vehicles", "fmtv_m1078_a1r",
                 lambda t: t.replace("[speed]\n", "[speed]\nmax_sped_kph = { value = 80.0, source = \"typo\" }\n"))
    err = _error(config.load_vehicle, path)
    assert err.key == "speed.max_sped_kph" and "unknown key" in err.message()


def test_value_without_source_is_refused(tmp_path):
    path = _copy(tmp_path, "vehicles", "fmtv_m1078_a1r",
                 lambda t: re.sub(r"(?m)^max_speed_kph = .*$", "max_speed_kph = 90.0", t))
    err = _error(config.load_vehicle, path)
    assert err.key == "speed.max_speed_kph" and "no source" in err.message()


def test_toml_syntax_error_gives_line(tmp_path):
    path = _copy(tmp_path, "fuels", "df2", lambda t: t + "broken = = 1\n")
    err = _error(config.load_fuel, path)
    assert err.line == len(path.read_text().splitlines()) and "TOML syntax error" in err.message()


def test_wot_power_inconsistent_with_torque_is_refused(tmp_path):
    path = _copy(tmp_path, "engines", "cat_c7", lambda t: t.replace("power_bhp = [76, 99,", "power_bhp = [76, 109,"))
    err = _error(config.load_engine, path)
    assert err.key == "wot.power_bhp[1]"


def test_rising_gear_ratio_is_refused(tmp_path):
    path = _copy(tmp_path, "transmissions", "allison_3700sp", lambda t: t.replace("2.240, 1.690", "1.590, 1.690"))
    err = _error(config.load_transmission, path)
    assert err.key == "gears.ratio[3]"


def test_stall_ratio_mismatch_is_refused(tmp_path):
    path = _copy(tmp_path, "transmissions", "allison_3700sp", lambda t: t.replace("torque_ratio = [1.98,",
                                                                                  "torque_ratio = [2.10,"))
    err = _error(config.load_transmission, path)
    assert err.key == "torque_converter.curve.torque_ratio"


def test_unordered_schedule_is_refused_naming_the_pair(tmp_path):
    """The §4.4 table as printed: up 3-4 28.23 > up 4-5 22.46 and down 5-4 24.05 > up 4-5 22.46."""
    def swap_back(text):
        head, _, tail = text.partition("[as_printed.up_kph]")
        head = head.replace('"3-4" = 22.46', '"3-4" = 28.23').replace('"4-5" = 28.23', '"4-5" = 22.46', 1)
        return head + "[as_printed.up_kph]" + tail
    path = _copy(tmp_path, "shift_schedules", "allison_experimental", swap_back)
    err = _error(config.load_shift_schedule, path)
    message = err.message()
    assert "up 3-4 28.23 km/h is not below up 4-5 22.46 km/h" in message
    assert "down 5-4 24.05 km/h is not below up 4-5 22.46 km/h" in message


def test_schedule_of_another_transmission_is_refused():
    schedule = config.load_shift_schedule("zf_base_fd")
    with pytest.raises(ConfigError, match="schedule is for transmission 'zf_astronic_12_implied'"):
        config.check_schedule_fits(schedule, config.load_transmission("allison_3700sp"))


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ConfigError, match="use one of: allison_3700sp"):
        config.load_transmission("allisson")


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        config.load_vehicle(tmp_path / "none.toml")


def test_bad_cycle_row_is_refused_with_its_line(tmp_path):
    src = ROOT / "cycles" / "ftp72.csv"
    lines = src.read_text().splitlines()
    lines[10] = "9,abc"
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        config.load_cycle(path)
    assert info.value.line == 11 and f"{path}:11:" in info.value.message()


@pytest.mark.parametrize("change,line,words", [
    ({10: "9,1.0,7"}, 11, "more fields"),  # a third field
    ({10: "9"}, 11, "missing"),  # a field short
    ({12: "9,1.0"}, 13, "rise strictly"),  # line 12 holds time 9 already: time does not rise
    ({1: "time_s,speed_ms"}, 2, "columns are time_s, speed_ms"),  # the header (under the attribution comment)
])
def test_cycle_csv_refusals_name_their_line(tmp_path, change, line, words):
    """The cycle reader (standard library csv) refuses a wide, short or backward row and a header without the
    columns, each with the file's own line number; a comment after a value, blank or whitespace lines and a
    byte-order mark are allowed, as pandas' reader allowed them."""
    lines = (ROOT / "cycles" / "ftp72.csv").read_text().splitlines()
    ok = tmp_path / "ok.csv"
    ok.write_text("\ufeff" + "\n".join(lines[:5] + ["", "   ", "3,0.0  # a comment after a value"] + lines[6:]) + "\n",
                  encoding="utf-8")  # a byte-order mark as spreadsheets write it, a blank and a whitespace line
    assert config.load_cycle(ok).time_s.size == len(lines) - 2  # not rows: the attribution, the header
    for k, text in change.items():
        lines[k] = text
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=words) as info:
        config.load_cycle(path)
    assert info.value.line == line and "\n" not in info.value.message()


def test_configs_are_immutable():
    v = config.load_vehicle("fmtv_m1078_a1r")
    with pytest.raises(AttributeError):
        v.test_mass_kg = 1.0
    with pytest.raises(TypeError):
        v.provenance["mass.test_mass_kg"] = None


def test_configs_root_can_be_moved(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "fuels", tmp_path / "fuels")
    monkeypatch.setenv("FMTVPROC_CONFIGS", str(tmp_path))
    assert config.load_fuel("df2").path == tmp_path / "fuels" / "df2.toml"


@pytest.mark.parametrize("edit, key, needle", [
    (lambda t: t.replace("[[coolant_temp_c]]", "[[coolant_temperature]]"), "coolant_temperature",
     "not a canonical channel"),
    (lambda t: t.replace("pgn = 65265\nspn = 84", "pgn = 65265"), "vehicle_speed_kph[0]", "needs pgn and spn"),
    (lambda t: t.replace("pgn = 65265\nspn = 84", 'pgn = 65265\nspn = 84\nsignal = "CCVS.Speed"'),
     "vehicle_speed_kph[0].signal", "not both"),
    (lambda t: t.replace("pgn = 65265\nspn = 84", 'signal = "WheelSpeed"'), "vehicle_speed_kph[0].signal",
     "MESSAGE.SIGNAL"),
    (lambda t: t.replace("pgn = 65265\nspn = 84", "pgn = 65265\nspn = 84\nscale = 0.0"),
     "vehicle_speed_kph[0].scale", "must not be zero"),
    (lambda t: t.replace("pgn = 65265\nspn = 84", "pgn = 65265\nspn = 84\nsource_adress = 0"),
     "vehicle_speed_kph[0].source_adress", "unknown key"),
])
def test_a_bad_channel_map_names_the_file_and_the_channel(tmp_path, edit, key, needle):
    """Channel maps (issue 21): a typo in a channel or a key, a source named by half, a zero scale."""
    err = _error(config.load_channel_map, _copy(tmp_path, "channels", "fmtv_m1078", edit))
    assert err.key == key and needle in err.message(), err.message()
