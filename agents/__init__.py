"""Learned isolators: datasets, torch classifiers and stable-baselines3 agents."""
