#!/usr/bin/env python3
"""Runs pytest on the given files for ctest, which knows pass, fail and skip but no partial skip.

  any test failed or errored        -> pytest's own exit status (a failure)
  else any test skipped             -> exit 77 (the tests' SKIP_RETURN_CODE), after printing every skipped test with
                                       its reason and how many ran: a pass would claim tests that did not run
  no test collected                 -> exit 1 (pytest's exit 5 must not read as a pass)
  else                              -> 0

tests/train/run_pytest.py uses run() with its own import check."""
import sys

import pytest


class Outcomes:
    def __init__(self):
        self.passed = 0
        self.skipped = []  # "node id: reason"

    def _skip(self, report):
        reason = report.longrepr[-1] if isinstance(report.longrepr, tuple) else str(report.longrepr or "")
        self.skipped.append(f"{report.nodeid}: {reason}")

    def pytest_runtest_logreport(self, report):
        if report.when == "call" and report.passed:
            self.passed += 1
        elif report.skipped:
            self._skip(report)

    def pytest_collectreport(self, report):
        if report.skipped:
            self._skip(report)


def run(args):
    """pytest on args (files, options); the exit status for ctest as above."""
    outcomes = Outcomes()
    rc = pytest.main(["-q", "-rs", "-p", "no:cacheprovider", *args], plugins=[outcomes])
    if rc not in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        return int(rc)
    if outcomes.skipped:
        for s in outcomes.skipped:
            print(f"skipped {s}")
        print(f"SKIP: {len(outcomes.skipped)} test(s) skipped, {outcomes.passed} passed")
        return 77
    if rc == pytest.ExitCode.NO_TESTS_COLLECTED or outcomes.passed == 0:
        print("FAIL: pytest collected no tests", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
