"""``python -m services.cli``: the ``pcm`` command."""

import sys

from . import main

sys.exit(main())
