"""The RL environment on the world: ``piano_env.PianoEnv`` and what one step of it is.

Observation layout, task reward, step-info table, ``EnvConfig``, and ``episode.play``, the one
episode loop evaluation, video and the sim node run. Imports ``world`` (and ``apr_hand``).
"""
