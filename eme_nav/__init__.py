"""eme-nav: a GPU-free Habitat-style exploration simulator and reward-free exploration learner."""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

# No TimeLimit: the env truncates at its own ``episode_steps`` (a keyword), which a TimeLimit fixed here
# could not follow; ExploreEnv.spec reports that length as ``max_episode_steps``.
register(id="eme_nav/Explore-v0", entry_point="eme_nav.env.explore:ExploreEnv", max_episode_steps=None)
# habitat's two goal tasks on the same env: a goal position, or a goal category (docs/tasks.md)
register(id="eme_nav/PointNav-v0", entry_point="eme_nav.env.explore:ExploreEnv", max_episode_steps=None,
         kwargs={"task": "pointgoal"})  # fmt: skip
register(id="eme_nav/ObjectNav-v0", entry_point="eme_nav.env.explore:ExploreEnv", max_episode_steps=None,
         kwargs={"task": "objectgoal", "semantic": True})  # fmt: skip
