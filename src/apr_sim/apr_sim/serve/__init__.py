"""The ROS 2 side of the sim: the ``piano_sim`` node (``piano_sim``: node and loop;
``sim_messages``: what it publishes; ``policy_client``: how it asks for actions), the
``policy_server`` node and its wire protocol, and the exported-policy reader (``policy_artifact``).
Imports ``env``, ``world`` and ``media``.
"""
