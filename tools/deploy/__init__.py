"""Off-board deploy tooling: `bundle.py` makes what `onboard/deploy/` installs and checks on the robot."""
