"""Datasets from bags, residual PPO with Adversarial Posture Regularization, baselines and evaluation."""
