"""`python -m onboard`: the on-board runtime, for robots without pip (see onboard.launcher)."""

import sys

from onboard.launcher import main

sys.exit(main())
