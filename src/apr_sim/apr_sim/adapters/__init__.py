"""PianoEnv behind other libraries' APIs: ``gym_env`` (gymnasium ``Env`` / ``VectorEnv``).
Imports ``env``, ``vec``, ``media`` and ``world``.
"""
