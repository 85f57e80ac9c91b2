"""ctest entry for the PyTorch tests: exit 77 (ctest SKIP_RETURN_CODE) with the reason when torch, numpy or pytest
cannot be imported; otherwise tests/python/run_pytest.py's run(): a failure fails, any skipped test makes the entry
a skip (each listed with its reason), no collected test is a failure."""

import os
import sys

try:
    import numpy  # noqa: F401
    import pytest  # noqa: F401
    import torch  # noqa: F401
except ImportError as e:
    print(f"SKIP: {sys.executable} cannot import {e.name} (the PyTorch port's tests need python3-torch, "
          "python3-numpy and python3-pytest)")
    sys.exit(77)

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, "..", "python"))
from run_pytest import run  # noqa: E402  (tests/python/run_pytest.py)

sys.exit(run(["-s", *[os.path.join(here, a) for a in sys.argv[1:]]]))
