"""``python -m remus_app`` is the ``remus`` command line."""

import sys

from .cli import main

sys.exit(main())
