"""Residual reinforcement-learning agents on top of MSMC (Stable-Baselines3)."""
