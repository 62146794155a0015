"""The ROS 2 side of the sim: the ``piano_sim`` node (``piano_sim``: node and loop;
``sim_messages``: what it publishes; ``policy_client``: how it asks for actions), the
``policy_server`` node and its wire protocol, the exported-policy reader (``policy_artifact``), and
the live ``hand_mirror`` (``hand_mirror``: the node; ``mirror_loop``: its real-time loop;
``mirror_calibration`` and ``mirror_control``: its math). Imports ``env``, ``world`` and ``media``.
"""
