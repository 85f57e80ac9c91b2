"""ctest entry for the PyTorch tests: exit 77 (ctest SKIP_RETURN_CODE) with the reason when torch, numpy or pytest
cannot be imported; pytest's exit 5 (no tests collected) is a failure, not a pass."""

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

here = os.path.dirname(os.path.abspath(__file__))
rc = pytest.main(["-q", "-s", "-p", "no:cacheprovider", *[os.path.join(here, a) for a in sys.argv[1:]]])
if rc == pytest.ExitCode.NO_TESTS_COLLECTED:
    print("FAIL: pytest collected no tests")
    sys.exit(1)
sys.exit(int(rc))
