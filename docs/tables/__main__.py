"""``python -m docs.tables [--check]``: rewrite (or check) the generated blocks of docs/RESULTS.md and README.md."""

import sys

from docs.tables import build

sys.exit(build.main())
