"""``python -m memix``: the same as the ``memix`` console script."""

import sys

from memix.cli import main

sys.exit(main())
