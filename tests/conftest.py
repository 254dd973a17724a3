"""Hypothesis profiles (docs/testing.md).

- ``ci``: Hypothesis's own, loaded by Hypothesis when it sees a CI environment (CI=true):
  derandomized, no database, so CI runs the same examples every time.
- ``local``: loaded here for a run by hand: random examples (a new seed each run, so bugs are
  searched for) and the example database, but no per-example deadline, because timings on a
  loaded two-core machine are not a property of the code.
- ``fresh``: ``local`` without the database: every run starts from nothing, as on a fresh clone.
- ``deep``: the nightly search of ``make test-deep``: 20 times the examples, random, no
  database, failures printed with their reproduction blob.

``--hypothesis-profile NAME`` (Hypothesis's pytest option) or ``HYPOTHESIS_PROFILE=NAME``
chooses one. Tests that set their own ``max_examples`` take it through ``support.examples``, so
a profile scales them too.
"""

from __future__ import annotations

import os
import tempfile

from hypothesis import HealthCheck, settings

# The stacks the tests start announce themselves here, not in the user's run folder, so that a
# tool a test runs by hand never joins a stack the user runs (runtime/run_state.py).
os.environ["ACTIVETELEOP_RUN_DIR"] = tempfile.mkdtemp(prefix="activeteleop-run-tests-")

settings.register_profile("local", deadline=None)
settings.register_profile("fresh", deadline=None, database=None)
settings.register_profile("deep", max_examples=2000, deadline=None, database=None,
                          print_blob=True, suppress_health_check=[HealthCheck.too_slow])

if "HYPOTHESIS_PROFILE" in os.environ:
    settings.load_profile(os.environ["HYPOTHESIS_PROFILE"])
elif settings.get_current_profile_name() == "default":
    settings.load_profile("local")
