"""apr_sim: the MuJoCo piano world, its RL environment, and the nodes that serve it, by concern.

    world/     the piano, the hands on their forearms, songs, fingering, trajectories, the IK prior
    env/       PianoEnv: observation, reward, step info, config, the episode loop
    vec/       batched PianoEnvs: shared-memory workers, Ray actors
    media/     video, audio, MuJoCo's viewer
    serve/     the ROS nodes (piano_sim, policy_server), their protocol, exported policy files
    adapters/  other libraries' APIs (gymnasium)

Imports run one way, world ← env ← {vec, media, serve, adapters} (serve may use media, adapters
may use vec and media), on top of apr_hand; ``tests/test_layering.py`` fails on an arrow the other
way. ``apr_sim.piano_sim`` and ``apr_sim.policy_server`` are the console entry points' old paths.
"""
