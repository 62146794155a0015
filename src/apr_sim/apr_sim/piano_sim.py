"""The old path of the ``piano_sim`` node, kept so ``python -m apr_sim.piano_sim`` still runs it: see
``apr_sim.serve.piano_sim``."""

import sys

from apr_sim.serve.piano_sim import main

if __name__ == "__main__":
    sys.exit(main())
