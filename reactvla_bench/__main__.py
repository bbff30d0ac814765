"""``python -m reactvla_bench``: the ``reactvla-bench`` command."""

import sys

from .cli import main

sys.exit(main())
