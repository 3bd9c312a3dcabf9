"""Suite-wide settings."""

from hypothesis import settings

# A loaded 2-core CI machine makes per-example timing meaningless: no deadlines.
settings.register_profile("gonio", deadline=None)
settings.load_profile("gonio")
