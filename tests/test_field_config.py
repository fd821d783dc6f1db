"""Field, config and calibration files: load, validate, one-line errors."""

import math
from pathlib import Path

import pytest

from onboard.landmarks.config import CONDITIONS, FilterConfig, apply_condition
from onboard.runtime.config import RobotConfig, load_config, load_robot_config
from onboard.landmarks.distance_correction import IDENTITY, DistanceCorrection, load_calibration
from onboard.errors import ConfigError
from onboard.landmarks.field import field_from_dict, load_field

ROOT = Path(__file__).resolve().parent.parent


def test_paper_field(field):
    assert (field.length, field.width) == (4.4, 2.9)
    kinds = [lm.kind for lm in field.landmarks]
    assert kinds.count("beacon") == 4 and kinds.count("goal") == 2
    assert all(lm.unique for lm in field.landmarks)
    # beacons stand beside the field, outside its lines
    assert all(abs(lm.x) > 2.2 and abs(lm.y) > 1.45 for lm in field.landmarks if lm.kind == "beacon")
    assert field_from_dict(field.to_dict()) == field


def base():
    return load_field().to_dict()


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["landmarks"].append(dict(d["landmarks"][0])), "duplicate id"),
        (lambda d: d.pop("width"), "missing key 'width'"),
        (lambda d: d.update(length=float("nan")), "length: must be finite"),
        (lambda d: d.update(width=-1.0), "width: must be > 0"),
        (lambda d: d["landmarks"][0].pop("x"), "missing key 'x'"),
        (lambda d: d["landmarks"][1].update(kind="tree"), "kind must be one of"),
        (lambda d: d["landmarks"][2].update(height=0), "height: must be > 0"),
        (lambda d: d["landmarks"][2].update(y="left"), "y: expected a number"),
        (lambda d: d.update(landmarks=[]), "non-empty array"),
        (lambda d: d.update(colour="green"), "unknown key 'colour'"),
    ],
)
def test_field_validation_errors(mutate, message):
    d = base()
    mutate(d)
    with pytest.raises(ConfigError) as e:
        field_from_dict(d, where="f.toml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_field_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown field 'nowhere'"):
        load_field("nowhere")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="bad.toml: invalid TOML"):
        load_field(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_field(tmp_path / "missing.toml")


def test_integer_landmark_ids(tmp_path, capsys):
    """Fields and logs may number their landmarks instead of naming them."""
    from hal.sim.scenarios import simulate
    from onboard.logs.log_format import LogWriter
    from tools.cli import main

    d = base()
    for k, lm in enumerate(d["landmarks"]):
        lm["id"] = k + 1
    f = field_from_dict(d)
    assert f.index[3] == 2
    log = tmp_path / "int.log"
    with LogWriter(log) as w:
        for rec in simulate(f, "figure-8", 10, seed=2):
            w.write(rec)
    assert main(["replay", str(log), "--out", str(tmp_path / "e.jsonl")]) == 0
    assert "(0 rejected)" in capsys.readouterr().out
    d["landmarks"][0]["id"] = True
    with pytest.raises(ConfigError, match="string or an integer"):
        field_from_dict(d)


def test_markers_are_not_unique_by_default():
    d = base()
    d["landmarks"] += [{"id": f"m{k}", "kind": "marker", "x": k, "y": 1.0, "height": 0.1} for k in range(3)]
    f = field_from_dict(d)
    assert list(f.look_alikes(f.index["m1"])) == [6, 7, 8]
    assert list(f.look_alikes(0)) == [0]


def test_shipped_config_is_the_defaults():
    assert load_config(ROOT / "onboard" / "data" / "configs" / "ers7.toml") == FilterConfig()
    assert load_config(None) == FilterConfig()
    assert load_robot_config(ROOT / "onboard" / "data" / "configs" / "ers7.toml") == RobotConfig()


def test_conditions_are_three_switches():
    assert set(CONDITIONS) == {"none", "hst", "dst", "fa", "dst+fa", "all"}
    for name in CONDITIONS:
        assert apply_condition(FilterConfig(), name).condition == name
    c = apply_condition(FilterConfig(), "dst+fa")
    assert (c.history, c.distance_updates, c.distance_correction) == (False, True, True)
    with pytest.raises(ConfigError, match="unknown condition"):
        apply_condition(FilterConfig(), "most")


@pytest.mark.parametrize(
    "text, message",
    [
        ("[filter]\nparticles = 0\n", "particles must be in"),
        ("[filter]\nparticle = 10\n", "unknown key 'particle'"),
        ("[filter.motion]\ntrans_per_metre = -1.0\n", "must be >= 0"),
        ("[filter.sensor]\ndistance_sigma = nan\n", "must be finite"),
        ("[filter.capped_step]\nup = 'big'\n", "expected a number"),
        ("[filter]\nhistory = 1\n", "expected true or false"),
        ("[lidar]\nfov = 1.0\n", "unknown table 'lidar'"),
        ("[camera]\nfov = 1.0\n", "camera: unknown key 'fov'"),
        ("[camera]\nhfov = 0\n", "hfov must be > 0"),
        ("[runtime]\ntask = 'dance'\n", "task must be one of scan, figure-8, points"),
        ("[runtime]\nrate = 0\n", "rate must be > 0"),
        ("[runtime]\ncpu_affinity = ['a']\n", "cpu_affinity[0]: expected an integer"),
        ("[runtime]\nodometry = 'gps'\n", "odometry must be one of walk-engine, legs"),
        ("[runtime]\nhal = 5\n", "runtime.hal: expected a string"),
        ("[behaviour]\nmax_speed = -1\n", "max_speed must be > 0"),
        ("[legs]\nupper = 0\n", "upper must be > 0"),
    ],
)
def test_config_validation_errors(tmp_path, text, message):
    p = tmp_path / "robot.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_robot_config(p)
    assert message in str(e.value) and str(p) in str(e.value)


def test_calibration_file(tmp_path):
    cal = DistanceCorrection((0.1, 0.9, 0.05, -0.001), (0.5, 4.0))
    p = tmp_path / "cal.toml"
    p.write_text(cal.to_toml() + "\n[statistics]\nrms = 0.01\n")
    loaded = load_calibration(p)
    assert loaded == cal
    assert load_calibration(None) is IDENTITY and IDENTITY.is_identity


def test_eq11_inside_and_linear_outside():
    a = (0.1, 0.9, 0.05, -0.001)
    cal = DistanceCorrection(a, (0.5, 4.0))
    x = 2.0
    y, inside = cal.correct([x])
    assert math.isclose(y[0], a[0] + a[1] * x + a[2] * x**2 + a[3] * x**3) and inside[0]
    # beyond the range: the tangent at 4 m
    f4 = a[0] + a[1] * 4 + a[2] * 16 + a[3] * 64
    d4 = a[1] + 2 * a[2] * 4 + 3 * a[3] * 16
    y, inside = cal.correct([6.0, 0.0])
    assert math.isclose(y[0], f4 + 2 * d4) and not inside[0] and not inside[1]
    f05 = a[0] + a[1] * 0.5 + a[2] * 0.25 + a[3] * 0.125
    assert math.isclose(y[1], f05 - 0.5 * (a[1] + a[2] + 0.75 * a[3]))
    # identity leaves distances alone
    assert IDENTITY.correct([3.0])[0][0] == 3.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "missing table [calibration]"),
        ("[calibration]\ncoefficients = [1, 2, 3, 4, 5]\nvalid_range = [0, 1]\n", "1 to 4 numbers"),
        ("[calibration]\ncoefficients = [0, 1]\nvalid_range = [2, 1]\n", "must exceed min"),
        ("[calibration]\ncoefficients = [0, inf]\nvalid_range = [0, 1]\n", "must be finite"),
        ("[calibration]\ncoefficients = [0, 1]\n", "valid_range must be"),
    ],
)
def test_calibration_errors(tmp_path, text, message):
    p = tmp_path / "cal.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_calibration(p)


def test_sim_fitted_calibration_removes_the_bias(field, calibration):
    """The FA correction is fitted on a separate run; on another run's samples it
    brings the worst relative error from ~20 % down to the paper's ~5 % scale."""
    import numpy as np

    from calib.samples import as_arrays, samples_from_records
    from hal.sim.scenarios import simulate

    measured, actual = as_arrays(samples_from_records(simulate(field, "random-walk", 60, seed=99), field))
    inside = (measured > calibration.valid_range[0]) & (measured < calibration.valid_range[1])
    raw_rel = (measured - actual) / actual
    fixed_rel = (calibration.correct(measured)[0] - actual) / actual
    far = actual > 3.0  # selected by the true distance: the correction inverts the mean measurement curve (test_calib)
    assert np.mean(raw_rel[far]) < -0.08  # the simulator underestimates far away (~10 % here)
    assert abs(np.mean(fixed_rel[inside & far])) < 0.03  # unbiased after correction
    assert np.sqrt(np.mean(fixed_rel[inside] ** 2)) < np.sqrt(np.mean(raw_rel[inside] ** 2))


def test_files_a_robot_toml_names_are_found_beside_it(tmp_path):
    """A robot's folder moves whole: its relative file paths are the TOML's folder's, its
    recordings folder (an output) the working directory's, a shipped field a name."""
    folder = tmp_path / "robot"
    folder.mkdir()
    (folder / "robot.toml").write_text('[runtime]\ncalibration = "cal.toml"\ncolour_table = "t/colours.msgpack"\n'
                                       'field = "my-field.toml"\ntelemetry_secret_key = "/abs/robot.key_secret"\n'
                                       'telemetry_clients = "clients"\n')
    rt = load_robot_config(folder / "robot.toml").runtime
    assert rt.calibration == str(folder / "cal.toml") and rt.colour_table == str(folder / "t" / "colours.msgpack")
    assert rt.field == str(folder / "my-field.toml") and rt.telemetry_clients == str(folder / "clients")
    assert rt.telemetry_secret_key == "/abs/robot.key_secret" and rt.recordings == "recordings"
    (folder / "named.toml").write_text('[runtime]\nfield = "paper"\n')
    assert load_robot_config(folder / "named.toml").runtime.field == "paper"


def test_a_config_written_as_toml_reads_back_the_same():
    import dataclasses
    import tomllib

    from onboard.runtime.settings import plain
    from onboard.tomlconf import dumps

    robot = load_robot_config("ers7")
    robot = dataclasses.replace(robot, runtime=dataclasses.replace(robot.runtime, cpu_affinity=(0, 1),
                                                                   hal='serial:///dev/tty"x"\\y?baud=1'))
    text = dumps(plain(robot), "a comment\nof two lines")
    assert text.startswith("# a comment\n# of two lines\n")
    assert tomllib.loads(text) == plain(robot)
    assert tomllib.loads(dumps({"t": {"a": float("inf"), "b": -float("inf"), "c": [1.5e-300, True]}})) == \
        {"t": {"a": float("inf"), "b": -float("inf"), "c": [1.5e-300, True]}}


@pytest.mark.parametrize("coefficients, valid_range, message", [
    ([3.0, -0.5], [0.3, 5.0], "decreases between 0.30 and 5.00 m"),
    ([0.0, 1.0, -0.2], [0.3, 5.0], r"decreases between 2\.[45]\d and 5\.00 m"),
    ([-1.0, 1.0], [0.3, 5.0], "not positive at 0.30 m"),
])
def test_a_calibration_that_decreases_or_goes_negative_is_refused(tmp_path, coefficients, valid_range, message):
    path = tmp_path / "cal.toml"
    path.write_text(f"[calibration]\ncoefficients = {coefficients}\nvalid_range = {valid_range}\n")
    with pytest.raises(ConfigError, match=message) as e:
        load_calibration(path)
    assert str(e.value).startswith(f"{path}: [calibration]: ")


def test_the_ers7_config_lists_every_key_a_legged_robot_reads_at_its_default():
    """configs/ers7.toml says it lists every key, each at its built-in default."""
    import dataclasses
    import tomllib
    from pathlib import Path

    import onboard
    from onboard.runtime.config import RobotConfig, load_robot_config

    path = Path(onboard.__file__).parent / "data" / "configs" / "ers7.toml"
    data = tomllib.loads(path.read_text())

    def missing(cls, table, where):
        out = []
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            if dataclasses.is_dataclass(default):
                out += missing(type(default), table.get(f.name, {}), f"{where}{f.name}.")
            elif f.name not in table:
                out.append(where + f.name)
        return out

    laser = ("scan.", "scanner.")  # a laser robot's tables: configs/pma0.toml
    assert [k for k in missing(RobotConfig, data, "") if not k.startswith(laser)] == []
    assert load_robot_config(str(path)) == RobotConfig()
