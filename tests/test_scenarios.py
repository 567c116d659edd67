"""Tests of the scenario schema and loader (c3bf.scenarios)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from c3bf.errors import ScenarioError
from c3bf.scenarios import EXPECT_KEYS, builtin_dir, list_scenarios, load_scenario

GOOD = '''
name = "demo"
description = "a test scenario"
duration = 2.0
dt = 0.01
control_rate = 20.0

[robot]
model = "unicycle"
state = [0.0, 0.0, 0.0, 0.15, 0.0]

[reference]
type = "goal"
goal = [2.0, 0.0]

[filter]
barrier = "c3bf"
gamma = 1.0
weights = [1.0, 0.5]

[[obstacles]]
shape = "circle"
center = [1.0, 0.0]
radius = 0.2

[[obstacles]]
shape = "ellipse"
center = [1.5, 0.5]
axes = [0.3, 0.1]
velocity = [0.0, -0.1]

[expect]
stops_short = true
'''


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


def test_builtins_load_and_list():
    rows = list_scenarios()
    assert len(rows) >= 20
    files = sorted(p.stem for p in builtin_dir().glob("*.toml"))
    assert [r.name for r in rows] == files  # file name == scenario name
    for name, model, desc in rows:
        sc = load_scenario(name)
        assert sc.model == model and desc and sc.description == desc
        assert set(sc.expect) <= set(EXPECT_KEYS)
        assert sc.substeps >= 1 and sc.control_steps >= 1


def test_good_file_and_path_loading(tmp_path):
    sc = load_scenario(write(tmp_path, GOOD))
    assert sc.name == "demo" and sc.model == "unicycle" and len(sc.obstacles) == 2
    assert sc.obstacles[1].kind == "ellipse" and list(sc.obstacles[1].velocity) == [0.0, -0.1]
    assert sc.agents[0].filter.weights == (1.0, 0.5) and sc.substeps == 5
    assert load_scenario(str(write(tmp_path, GOOD))).name == "demo"


def _mutate(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


CASES = [
    # (old, new, key path in the message, what is expected)
    ('control_rate = 20.0', 'control_rate = 20.0\ncolour = "red"', "colour", "no such key"),
    ('radius = 0.2', 'radius = 0.2\nradios = 1', r"obstacles\[0\]\.radios", "no such key"),
    ('axes = [0.3, 0.1]', 'axes = [0.3, 0.1]\nradius = 0.3', r"obstacles\[1\]\.radius", "no 'radius'"),
    ('radius = 0.2', 'radius = "big"', r"obstacles\[0\]\.radius", "finite number"),
    ('radius = 0.2', 'radius = -0.2', r"obstacles\[0\]\.radius", "> 0"),
    ('duration = 2.0\n', '', "duration", "required"),
    ('state = [0.0, 0.0, 0.0, 0.15, 0.0]', 'state = [0.0, 0.0, 0.0]', r"robot\.state", "5 numbers"),
    ('state = [0.0, 0.0, 0.0, 0.15, 0.0]', '', r"robot\.state", "required"),
    ('goal = [2.0, 0.0]', 'goal = [2.0, "x"]', r"reference\.goal\[1\]", "a number"),
    ('goal = [2.0, 0.0]', '', r"reference\.goal", "required"),
    ('gamma = 1.0', 'gamma = true', r"filter\.gamma", "finite number"),
    ('barrier = "c3bf"', 'barrier = "magic"', r"filter\.barrier", "one of"),
    ('weights = [1.0, 0.5]', 'weights = [1.0, 0.5, 2.0]', r"filter\.weights", "2 numbers"),
    ('model = "unicycle"', 'model = "hovercraft"', r"robot\.model", "one of"),
    ('shape = "circle"', 'shape = "sphere"', r"obstacles\[0\]\.shape", "2D shape"),
    ('shape = "circle"', 'shape = "blob"', r"obstacles\[0\]\.shape", "one of"),
    ('stops_short = true', 'stops_short = "yes"', r"expect\.stops_short", "true or false"),
    ('stops_short = true', 'flies = true', r"expect\.flies", "no such key"),
    ('control_rate = 20.0', 'control_rate = 30.0', "control_rate", "whole number"),
    ('[robot]', '[robot]\nparams = { l = -1.0 }', r"robot\.params", "l >= 0"),
    ('[robot]', '[robot]\nparams = { wheels = 3 }', r"robot\.params\.wheels", "a parameter of model 'unicycle'"),
    ('type = "goal"', 'type = "wander"', r"reference\.type", "one of"),
    ('goal = [2.0, 0.0]', 'goal = [2.0, 0.0]\ngains = { k_v = "fast" }', r"reference\.gains\.k_v", "number"),
    # issue 10: checked at load time, with the key path the user wrote
    ('barrier = "c3bf"', 'barrier = "c3bf"\noptions = { foo = 1.0 }', r"filter\.options\.foo",
     "an option of barrier 'c3bf' (it takes no options)"),
    ('barrier = "c3bf"', 'barrier = "hocbf"\noptions = { k2 = 1.0 }', r"filter\.options\.k2", "it takes ['k1']"),
    ('gamma = 1.0', 'gamma = 1.0\nu_min = [1.0, 1.0]\nu_max = [0.0, 0.0]', r"filter\.u_min\[0\]",
     "expected u_min[0] <= u_max[0], got u_min[0] = 1 and u_max[0] = 0"),
    ('gamma = 1.0', 'gamma = 1.0\nu_min = [100.0, -1.0]', r"filter\.u_min\[0\]", "(the model's default)"),
    ('gamma = 1.0', 'gamma = 1.0\nu_min = [inf, -1.0]', r"filter\.u_min\[0\]", "a lower bound < inf"),
    ('gamma = 1.0', 'gamma = 1.0\nu_max = [1.0, -inf]', r"filter\.u_max\[1\]", "an upper bound > -inf"),
    ('goal = [2.0, 0.0]', 'goal = [2.0, 0.0]\ngains = { foo = 1.0 }', r"reference\.gains\.foo", "a gain among"),
    ('[robot]', '[robot]\nparams = { l = "x" }', r"robot\.params\.l", "expected a finite number, got 'x'"),
    ('[robot]', '[robot]\nparams = { v_max = -1.0 }', r"robot\.params\.v_max", "a speed > 0"),
    ('duration = 2.0', 'duration = 1e9', "duration", "integration steps, more than the limit"),
    ('dt = 0.01', 'dt = 1e-9', "duration", "--allow-long"),
]


@pytest.mark.parametrize("old,new,path,expected", CASES)
def test_errors_name_file_key_and_expectation(tmp_path, old, new, path, expected):
    f = write(tmp_path, _mutate(GOOD, old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(f)
    msg = str(err.value)
    # "<file>: <key path>: <what was expected>, got ..."
    assert re.match(rf"{re.escape(str(f))}: {path}: ", msg), msg
    assert expected in msg, msg


def test_agents_table(tmp_path):
    text = GOOD + '''
[[agents]]
name = "other"
state = [2.0, 0.1, 3.14, 0.15, 0.0]
[agents.reference]
type = "goal"
goal = [0.0, 0.1]
'''
    sc = load_scenario(write(tmp_path, text))
    assert [a.name for a in sc.agents] == ["robot", "other"]
    assert sc.agents[1].filter == sc.agents[0].filter
    bad = text.replace('state = [2.0, 0.1, 3.14, 0.15, 0.0]', 'state = [2.0, 0.1]')
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.state"):
        load_scenario(write(tmp_path, bad))
    bad = text.replace('[agents.reference]\ntype = "goal"\ngoal = [0.0, 0.1]\n', '')
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.reference.*required"):
        load_scenario(write(tmp_path, bad))


def test_not_toml_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
    with pytest.raises(ScenarioError, match="unknown scenario 'no_such_thing'"):
        load_scenario("no_such_thing")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.toml")


def test_error_is_a_value_error(tmp_path):
    with pytest.raises(ValueError):
        load_scenario(write(tmp_path, _mutate(GOOD, "dt = 0.01", "dt = 0")))


# ---------------------------------------------------------------- issue 10: files and limits
def test_good_variants_of_the_checked_keys_still_load(tmp_path):
    sc = load_scenario(write(tmp_path, _mutate(GOOD, 'barrier = "c3bf"', 'barrier = "hocbf"\noptions = { k1 = 2.0 }')))
    assert sc.agents[0].filter.options == {"k1": 2.0}
    sc = load_scenario(write(tmp_path, _mutate(GOOD, "gamma = 1.0", "gamma = 1.0\nu_min = [-1.0, -inf]\nu_max = [1.0, inf]")))
    assert sc.agents[0].filter.u_max == (1.0, float("inf"))
    sc = load_scenario(write(tmp_path, _mutate(GOOD, "[robot]", "[robot]\nparams = { v_max = 0.5 }")))
    assert sc.agents[0].params == {"v_max": 0.5}


def test_long_scenario_loads_with_allow_long(tmp_path):
    f = write(tmp_path, _mutate(GOOD, "duration = 2.0", "duration = 1e5"))
    with pytest.raises(ScenarioError, match="10,000,000 integration steps"):
        load_scenario(f)
    assert load_scenario(f, allow_long=True).duration == 1e5


def test_bom_is_stripped_and_non_utf8_is_one_line(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert load_scenario(f).name == "demo"
    f.write_bytes(GOOD.replace("a test scenario", "caf\xe9").encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"bom\.toml: expected UTF-8 text, got byte 0xe9 at offset \d+$"):
        load_scenario(f)


def test_file_size_directory_and_obstacle_limits(tmp_path):
    from c3bf import _checks

    big = tmp_path / "big.toml"
    big.write_text(GOOD + "#" * _checks.MAX_SCENARIO_BYTES)
    with pytest.raises(ScenarioError, match="at most 1,048,576 bytes"):
        load_scenario(big)
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    def with_obstacles(k: int) -> str:  # GOOD has 2 of them
        return GOOD + "".join(f'\n[[obstacles]]\nshape = "circle"\ncenter = [{5 + i}.0, 3.0]\nradius = 0.1\n'
                              for i in range(k - 2))

    assert len(load_scenario(write(tmp_path, with_obstacles(_checks.MAX_OBSTACLES))).obstacles) == _checks.MAX_OBSTACLES
    with pytest.raises(ScenarioError, match="obstacles: expected at most 1,000 obstacles, got 1,001"):
        load_scenario(write(tmp_path, with_obstacles(_checks.MAX_OBSTACLES + 1)))


def test_simulate_refuses_too_many_steps_before_any_work(tmp_path):
    from c3bf.errors import C3BFInputError
    from c3bf.sim import simulate

    sc = load_scenario(write(tmp_path, GOOD))
    with pytest.raises(C3BFInputError, match=r"simulate: duration 1e\+09 s at dt = 0.01 s is 100,000,000,000"):
        simulate(sc, duration=1e9)
    with pytest.raises(C3BFInputError, match="--allow-long"):
        simulate(sc, dt=1e-8, duration=1.0)


def test_simulate_progress_bar_on_request(tmp_path, capsys):
    from c3bf.sim import simulate

    sc = load_scenario(write(tmp_path, GOOD))
    simulate(sc, duration=0.5, progress=True)
    assert "simulate demo" in capsys.readouterr().err
    simulate(sc, duration=0.5)  # short run, default: no bar
    simulate(sc, duration=0.5, progress=False)
    assert capsys.readouterr().err == ""
