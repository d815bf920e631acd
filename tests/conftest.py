"""Settings for the whole suite.

Hypothesis draws new examples on every run, which is how it finds bugs; in CI that would make
a red build depend on luck. ``.ci/run`` therefore sets ``CPIH_HYPOTHESIS_PROFILE=ci``: the
examples are derived from each test's name (the same on every run and machine), so CI judges
the code, and a developer's run (no variable) keeps exploring. ``CPIH_EXAMPLES_SCALE``
(tests/geometry/conftest.py) multiplies the example counts for a thorough local hunt.
"""

from __future__ import annotations

import os
import signal

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.load_profile(os.environ.get("CPIH_HYPOTHESIS_PROFILE", "default"))

# A shell starts background commands with SIGINT ignored, and an ignored signal stays ignored in
# every child process: the Ctrl-C tests would then time out for a reason that is not the code's.
# Restoring Python's handler here makes the children start with the default disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
