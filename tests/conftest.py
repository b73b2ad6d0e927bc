"""Hypothesis profiles: ``ci`` (the default) is derandomized with a fixed number of examples,
so a run finds the same examples every time and the same test catches the same bug;
``dev`` explores (random seeds, more examples): ``HYPOTHESIS_PROFILE=dev python -m pytest``."""

import atexit
import os
import shutil
import tempfile

from hypothesis import settings

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None, print_blob=True)
settings.register_profile("dev", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Compiled NLP libraries (mpc_stl.problem.compiled) go to a cache of this test session only,
# so that no test reads or fills the user's cache (subprocesses inherit it).
_CACHE = tempfile.mkdtemp(prefix="mpc-stl-test-cache-")
os.environ["MPC_STL_CACHE"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
