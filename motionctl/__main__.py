"""``python -m motionctl ...``: the same as the ``motionctl`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
