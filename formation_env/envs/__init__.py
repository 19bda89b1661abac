"""The environment shells over :class:`formation_env.core.FormationCore`."""
