"""`python -m onboard`: the on-board runtime, for robots without pip (see onboard.runtime.launcher)."""

import sys

from onboard import without_openssl

without_openssl()  # before numpy is imported (onboard.without_openssl)

from onboard.runtime.launcher import main  # noqa: E402 (after the line above, which must come first)

sys.exit(main())
