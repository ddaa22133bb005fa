"""``python -m bclfilter ...`` is the ``bclfilter`` command."""

import sys

from bclfilter.cli import main

sys.exit(main())
