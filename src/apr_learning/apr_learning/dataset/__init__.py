"""Stage 1: the reference dataset, from bags of retargeted hand motion to Φ-transitions.

``python -m apr_learning.dataset BAG... -o OUT`` builds one (``build.main``).
"""
