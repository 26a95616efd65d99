"""Exploration bonuses, one file each, behind :class:`eme_nav.bonus.base.Bonus`."""
