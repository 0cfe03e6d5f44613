import faulthandler
import os
import sys

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("IRMAP_NO_USER_SETTINGS", "1")

# pytest-timeout (300 s, pyproject.toml) reports a hung test from a Python
# thread, which needs the interpreter lock. A test stuck in native code that
# holds the lock would hang the run for good; faulthandler's watchdog is a
# native thread: it prints every thread's stack and ends the run, a minute
# after pytest-timeout would have.
WATCHDOG_S = 360


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True, file=sys.__stderr__)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
