"""Scenarios as tests: ``fleet test`` (discover, run each on an engine, judge it by its own
``[checks]``, write JUnit XML) and the pytest plugin that hands a user's own tests a run."""
