"""``python -m docs.tables [--check]``: rewrite (or check) the generated blocks of RESULTS.md, USAGE.md, BENCHMARKS.md."""

import sys

from docs.tables import build

sys.exit(build.main())
