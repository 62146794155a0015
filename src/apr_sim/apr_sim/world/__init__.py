"""The piano world: what the simulation is, with no notion of an episode or a policy.

The 88-key piano geometry and MJCF scene, the two Shadow Hands on their forearms (``env_model``),
songs (MIDI, PianoMime folders, the bundled ones), fingering, fingertip trajectories and the
closed-loop IK prior. Imports only ``apr_hand`` (and itself).
"""
