"""``python -m cdpm_fk.replay``: replay a bag (see :mod:`cdpm_fk.tools.replay`)."""

import sys

from .tools.replay import main

if __name__ == '__main__':
    sys.exit(main())
