"""PPO over the batched exploration environment: encoders, policy, rollout storage, the update, the loop."""
