"""``python -m qr01.cli``: the same as the ``qr01`` console script."""

import sys

from qr01.cli.main import main

sys.exit(main())
