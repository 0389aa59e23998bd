"""``python -m stemflex.daemon.cli``: the same as the ``stemflex`` console script."""

import sys

from stemflex.daemon.cli import main

sys.exit(main())
