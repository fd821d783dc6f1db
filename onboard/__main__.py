"""`python -m onboard`: the on-board runtime, for robots without pip (see onboard.runtime.launcher)."""

import sys

from onboard.runtime.launcher import main

sys.exit(main())
