import os

from hypothesis import settings

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("IRMAP_NO_USER_SETTINGS", "1")

# Property tests draw the same examples on every run, so a run's verdict does
# not depend on luck; HYPOTHESIS_PROFILE=explore draws new random ones (and
# more of them) to look for failures while developing.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
