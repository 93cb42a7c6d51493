"""``python -m periodic_ocp.cli``: the ``periodic-ocp`` command."""

import sys

from .main import main

if __name__ == "__main__":
    sys.exit(main())
