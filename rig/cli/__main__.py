"""`python -m rig.cli`: the same as `wiprig`."""

import sys

from rig.cli import main

sys.exit(main())
