"""Batched PianoEnvs behind one ``VecEnv`` interface: shared-memory worker processes (``vec_env``),
Ray actors (``ray_vec_env``) or MuJoCo Warp worlds (``batched``), chosen by
``vec_backends.make_vec_env``. Imports ``env``, ``batched`` and
``world``.
"""
