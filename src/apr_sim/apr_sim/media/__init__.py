"""What people watch and hear: offscreen video (``render``), synthesised piano audio (``audio``),
posture videos, and MuJoCo's passive viewer. Imports ``env`` and ``world``.
"""
