"""A robot's files, loaded and validated as the runtime will load them: its config,
field, calibration, colour table and (a laser robot) map. Each failure is the
loader's own one-line ConfigError naming the file."""

from pathlib import Path

from onboard.landmarks.distance_correction import load_calibration
from onboard.landmarks.field import load_field
from onboard.runtime.config import load_robot_config
from onboard.vision.colour_table import load_colour_table


def load_files(config, map_yaml=None):
    """(robot config, field, one short description per file) of robot TOML `config`."""
    robot = load_robot_config(config)
    rt = robot.runtime
    particles = robot.scan.particles if map_yaml else robot.filter.particles
    lines = [f"{Path(config).name} ({particles} particles, {rt.rate:g} Hz, hal {rt.hal})"]
    field = load_field(rt.field)
    lines.append(f"field {field.name} ({len(field.landmarks)} landmarks)")
    if rt.calibration:
        cal = load_calibration(rt.calibration)
        lo, hi = cal.valid_range
        lines.append(f"calibration {Path(rt.calibration).name} (valid {lo:g}-{hi:g} m)")
    else:
        lines.append("no calibration (distances uncorrected)")
    if rt.colour_table:
        table = load_colour_table(rt.colour_table)
        lines.append(f"colour table {Path(rt.colour_table).name} ({len(table.classes) - 1} colours)")
    if map_yaml:
        from onboard.laser.occupancy_map import load_map

        grid = load_map(map_yaml)
        h, w = grid.obstacle.shape
        lines.append(f"map {Path(map_yaml).name} ({w}x{h} cells of {grid.resolution:g} m)")
    return robot, field, lines


def load_robot_files(folder, manifest):
    """`load_files` for the robot files a bundle's (or an installed release's) manifest names."""
    robot = manifest.get("robot", {})
    config = Path(folder) / robot.get("config", "robot/robot.toml")
    map_yaml = Path(folder) / robot["map"] if robot.get("map") else None
    return load_files(config, str(map_yaml) if map_yaml else None)
