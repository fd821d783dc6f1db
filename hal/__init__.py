"""Hardware abstraction: camera, joint odometry, range scanner backends.

The landmark-level simulator (`hal.sim.simulator`, `hal.sim.scenarios`) is a backend
like any other. onboard/ may use hal/; hal/ never imports tools/.
"""
