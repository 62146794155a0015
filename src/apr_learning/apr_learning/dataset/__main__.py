"""``python -m apr_learning.dataset``: build a reference dataset from bags (``build.main``)."""

from apr_learning.dataset.build import main

raise SystemExit(main())
