"""``python -m sim.ur.child``: the controller process behind :class:`sim.ur.server.URSimulator`."""

import sys

from .server import serve_stdio

if __name__ == "__main__":
    sys.exit(serve_stdio())
