"""``python -m apr_learning.train``: the training command (``apr_learning.rl.train.main``)."""

from apr_learning.rl.train import main

if __name__ == "__main__":
    raise SystemExit(main())
