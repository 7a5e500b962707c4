"""``python -m rig.cli``: the dip-rig command line."""

import sys

from rig.cli.main import main

sys.exit(main())
