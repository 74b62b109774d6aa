"""``python -m clusterspace`` = ``cluster``."""

import sys

from clusterspace.cli import main

sys.exit(main())
