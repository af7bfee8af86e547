"""``python -m cdpm_fk.calibrate``: calibrate from a bag (:mod:`cdpm_fk.tools.calibrate`)."""

import sys

from .tools.calibrate import main

if __name__ == '__main__':
    sys.exit(main())
