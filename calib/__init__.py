"""Distance-polynomial calibration (off the robot's hot path; uses onboard/)."""
