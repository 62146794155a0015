"""Batched piano worlds on one device: MuJoCo Warp physics, torch for everything around it.

``box_qp`` (a batched box-constrained QP), ``site_jacobian`` (translational site Jacobians from
kinematics), ``batched_ik`` (PianoMime's per-hand QP prior for all worlds at once) and ``warp_env``
(``WarpPianoEnv``, N worlds with the ``VecPianoEnv`` interface). Only ``warp_env`` imports Warp.
"""
