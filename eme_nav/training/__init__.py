"""The training loop and evaluation: PPO + a bonus over the batched environment."""
