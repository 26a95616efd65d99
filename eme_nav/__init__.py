"""eme-nav: a GPU-free Habitat-style exploration simulator and reward-free exploration learner."""

__version__ = "0.1.0"
