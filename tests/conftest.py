import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("IRMAP_NO_USER_SETTINGS", "1")
