#!/usr/bin/env python3
"""Runs pytest on the given files for ctest.

Exit 77 (the tests' SKIP_RETURN_CODE) when every test was skipped, 1 when no test was collected (pytest's exit 5 must
not read as a pass), else pytest's own exit status."""
import sys

import pytest


class Outcomes:
    def __init__(self):
        self.ran = 0
        self.skipped = 0

    def pytest_runtest_logreport(self, report):
        if report.when == "call" and not report.skipped:
            self.ran += 1
        elif report.skipped:
            self.skipped += 1

    def pytest_collectreport(self, report):
        if report.skipped:
            self.skipped += 1


def main():
    outcomes = Outcomes()
    rc = pytest.main(["-q", "-rs", "-p", "no:cacheprovider", *sys.argv[1:]], plugins=[outcomes])
    if rc == pytest.ExitCode.NO_TESTS_COLLECTED and outcomes.skipped == 0:
        print("run_pytest: no tests collected", file=sys.stderr)
        return 1
    if rc in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED) and outcomes.ran == 0:
        print(f"run_pytest: all {outcomes.skipped} skipped", file=sys.stderr)
        return 77
    return int(rc)


if __name__ == "__main__":
    sys.exit(main())
