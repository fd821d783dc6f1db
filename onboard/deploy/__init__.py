"""Deploying on a robot, the parts that run there with the robot's four libraries:
the bundle's manifest and its hashes (`manifest.py`), the checks of a target and
its self-benchmark (`check.py`, `benchmark.py`), the offline installer and the
systemd unit it writes (`install.py`, `systemd_unit.py`). `legged-mcl deploy
bundle` (tools/deploy) makes the bundle on a laptop; docs/deploy.md is the how-to.
"""
