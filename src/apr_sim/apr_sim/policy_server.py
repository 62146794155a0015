"""The old path of the ``policy_server`` node, kept so ``python -m apr_sim.policy_server`` still runs it: see
``apr_sim.serve.policy_server``."""

import sys

from apr_sim.serve.policy_server import main

if __name__ == "__main__":
    sys.exit(main())
