"""The hostile probes (issue 25), a package so that the servers they share live only as
long as the probes do (package-scoped fixtures in conftest.py)."""
