"""``python -m eme_nav``: the ``eme-nav`` command."""

import sys

from eme_nav.cli import main

sys.exit(main())
