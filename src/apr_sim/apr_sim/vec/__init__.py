"""Batched PianoEnvs behind one ``VecEnv`` interface: shared-memory worker processes (``vec_env``)
and Ray actors (``ray_vec_env``), chosen by ``vec_backends.make_vec_env``. Imports ``env`` and
``world``.
"""
