"""``python -m clusterspace`` = ``cluster``; a Ctrl-C while importing exits 130 quietly."""

import sys

try:
    from clusterspace.cli import main
except KeyboardInterrupt:
    sys.exit(130)

sys.exit(main())
