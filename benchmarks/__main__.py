"""``python -m benchmarks [--full] [--only ...] [--out DIR] [--compare FILE]``."""

import sys

from .runner import main

sys.exit(main())
