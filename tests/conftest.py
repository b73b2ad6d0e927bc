"""Project-wide test settings: one fixed hypothesis profile, so every run draws the same
examples (a failure seen once is seen again, on any machine)."""

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None)
settings.load_profile("ci")
