"""Safety config: the shipped file loads, bad fields name file and field, and the
simulated controller's braking table passes the checks."""

from __future__ import annotations

from pathlib import Path

import pytest

from bus.errors import ConfigError
from configs import CONFIGS_DIR
from kinematics import load_robot_config
from safety import (
    BrakingTable,
    braking_points_for_controller,
    check_safety_config,
    load_safety_config,
)
from safety.config import SafetyConfig
from sim.controller import ControllerSettings

GOOD = (CONFIGS_DIR / "safety.toml").read_text()


def test_the_shipped_config_loads() -> None:
    config = load_safety_config(CONFIGS_DIR / "safety.toml")
    assert config.braking[-1].speed_fraction == 1.0
    assert config.ssm.reaction_time_s >= config.freshness.skeletons_max_age_s


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("reaction_time_s = 0.15", "reaction_time_s = -1"), "ssm.reaction_time_s"),
        (("reaction_time_s = 0.15", "reaction_time_s = 0.05"), "ssm.reaction_time_s"),
        (('mode = "ssm"', 'mode = "fast"'), "mode"),
        (("slow_scale = 0.25", "slow_scale = 1.5"), "zones.slow_scale"),
        (("slow_distance_m = 1.0", "slow_distance_m = 0.01"), "zones.slow_distance_m"),
        (
            ("stopping_distance_m = 3.9030", "stopping_distance_m = 2.8"),
            "braking[5].stopping_distance_m",
        ),
        (("stopping_time_s = 0.2167", "stopping_time_s = 0.1"), "braking[5].stopping_time_s"),
        (("\nspeed_fraction = 1.0", "\nspeed_fraction = 0.9"), "braking[5].speed_fraction"),
        (("max_rise_per_s = 0.5", "max_rise_per_s = 0.5\nbogus_s = 1"), "hysteresis"),
        # 0 would take a person whose speed is not measured as standing still.
        (
            ("default_human_speed_m_s = 1.6", "default_human_speed_m_s = 0"),
            "ssm.default_human_speed_m_s",
        ),
    ],
)
def test_a_bad_field_is_named(tmp_path: Path, edit: tuple[str, str], field: str) -> None:
    old, new = edit
    assert old in GOOD
    path = tmp_path / "safety.toml"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        load_safety_config(path)
    assert err.value.file == str(path)
    assert err.value.field.startswith(field)


def test_a_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_safety_config(tmp_path / "none.toml")


def test_the_simulated_controller_braking_table_is_valid_and_matches_its_model() -> None:
    robot = load_robot_config(CONFIGS_DIR / "robots/lrmate200ib_opw.toml")
    settings = ControllerSettings()
    rows = braking_points_for_controller(
        settings.reaction_s, settings.brake_decel_factor, robot, samples=11
    )
    check_safety_config(SafetyConfig(braking=rows))
    table = BrakingTable.from_points(rows)
    # Full speed: reaction, then the slowest-braking joint at its limit.
    vmax = robot.velocity_limits()
    brake = [j.acceleration_rad_s2 * settings.brake_decel_factor for j in robot.joints]
    tau = max(v / b for v, b in zip(vmax, brake, strict=True))
    assert table.stopping_time_s(1.0) == pytest.approx(settings.reaction_s + tau)
    assert table.stopping_time_s(0.0) == pytest.approx(settings.reaction_s)
    # The shipped config's rows are these, rounded up.
    shipped = load_safety_config(CONFIGS_DIR / "safety.toml")
    sim6 = braking_points_for_controller(
        settings.reaction_s, settings.brake_decel_factor, robot, samples=6
    )
    for a, b in zip(shipped.braking, sim6, strict=True):
        assert a.speed_fraction == pytest.approx(b.speed_fraction)
        assert b.stopping_time_s <= a.stopping_time_s <= b.stopping_time_s + 1e-4
        assert b.stopping_distance_m <= a.stopping_distance_m <= b.stopping_distance_m + 1e-4
