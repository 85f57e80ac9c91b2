"""ctest entry for the PyTorch tests. Exit 77 (ctest SKIP_RETURN_CODE) with the reason when torch, numpy or pytest
cannot be imported, or when every collected test skipped itself; pytest's exit 5 (no tests collected) is a failure."""

import os
import sys

try:
    import numpy  # noqa: F401
    import pytest
    import torch  # noqa: F401
except ImportError as e:
    print(f"SKIP: {sys.executable} cannot import {e.name} (the PyTorch port's tests need python3-torch, "
          "python3-numpy and python3-pytest)")
    sys.exit(77)


class Outcomes:
    def __init__(self):
        self.passed, self.skipped = 0, []

    def pytest_runtest_logreport(self, report):
        if report.when == "call" and report.passed:
            self.passed += 1
        elif report.skipped:
            self.skipped.append(f"{report.nodeid}: {report.longrepr[-1] if isinstance(report.longrepr, tuple) else ''}")


here = os.path.dirname(os.path.abspath(__file__))
outcomes = Outcomes()
rc = pytest.main(["-q", "-s", "-p", "no:cacheprovider", *[os.path.join(here, a) for a in sys.argv[1:]]],
                 plugins=[outcomes])
for s in outcomes.skipped:
    print(f"skipped {s}")
if rc == pytest.ExitCode.NO_TESTS_COLLECTED:
    print("FAIL: pytest collected no tests")
    sys.exit(1)
if rc == pytest.ExitCode.OK and outcomes.passed == 0 and outcomes.skipped:
    print("SKIP: every test skipped itself")
    sys.exit(77)
sys.exit(int(rc))
