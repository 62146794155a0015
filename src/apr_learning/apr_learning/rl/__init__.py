"""Stage 2: residual PPO with Adversarial Posture Regularization (the paper's three phases).

``train.train`` reads top to bottom against the paper: rollout (``collect``), the APR update
(``apr``, ``discriminator``, ``replay``), GAE (``gae``) and PPO (``ppo``) on ``policy``'s actor-critic;
``config`` holds every hyper-parameter, ``learner``/``checkpoint``/``export`` what a run keeps.
"""
