"""Scenarios: TOML data files, their schema and the loader (see ``docs/scenarios.md``).

>>> from c3bf.scenarios import load_scenario, list_scenarios
>>> sc = load_scenario("unicycle_braking")
>>> sc.model
'unicycle'

Timing maths: the plant is integrated with fixed-step RK4 at ``dt``; the
controller and filter run at ``control_rate`` with a zero-order hold, i.e.
``1 / (control_rate dt)`` RK4 steps per held input.
"""

from c3bf.scenarios.loader import (
    EXPECT_KEYS,
    AgentSpec,
    FilterSpec,
    ReferenceSpec,
    Scenario,
    ScenarioInfo,
    builtin_dir,
    list_scenarios,
    load_scenario,
    parse_scenario,
)

__all__ = [
    "EXPECT_KEYS",
    "AgentSpec",
    "FilterSpec",
    "ReferenceSpec",
    "Scenario",
    "ScenarioInfo",
    "builtin_dir",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]
