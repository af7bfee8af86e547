"""``python -m cdpm_fk.record``: record a bag (see :mod:`cdpm_fk.tools.record`)."""

import sys

from .tools.record import main

if __name__ == '__main__':
    sys.exit(main())
