"""eme-nav: a GPU-free Habitat-style exploration simulator and reward-free exploration learner."""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

register(id="eme_nav/Explore-v0", entry_point="eme_nav.env.explore:ExploreEnv", max_episode_steps=None)
