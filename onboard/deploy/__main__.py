"""`python -m onboard.deploy check|install|activate` (onboard.deploy.cli)."""

import sys

from onboard.deploy.cli import main

sys.exit(main())
