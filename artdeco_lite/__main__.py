"""``python -m artdeco_lite ...`` (and the ``artdeco-lite`` script): see :mod:`artdeco_lite.apps.cli`."""
import sys

from .apps.cli import main

if __name__ == "__main__":
    sys.exit(main())
