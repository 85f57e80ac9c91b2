#!/usr/bin/env python3
"""ctest python.pip_install: `pip install --no-build-isolation --no-index SOURCE` into a fresh venv made with
--system-site-packages (numpy, torch from the system), then the module is imported from another folder, with no
PYTHONPATH, and must come from the venv with the CMake project's version and the package's metadata.

  pip_install.py SOURCE_DIR WORK_DIR CMAKE_BUILD_DIR EXPECTED_VERSION
Exit 77 (skip) when venv or ensurepip is missing (Debian: python3-venv)."""
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile


def main():
    source, work, cmake_build, expected = sys.argv[1:5]
    if importlib.util.find_spec("venv") is None or importlib.util.find_spec("ensurepip") is None:
        print(f"skip: {sys.executable} has no venv/ensurepip (Debian: apt-get install python3-venv)")
        return 77
    venv = os.path.join(work, "venv")
    shutil.rmtree(venv, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", venv], check=True)
    python = os.path.join(venv, "bin", "python")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["AFG_CMAKE_BUILD_DIR"] = cmake_build
    subprocess.run([python, "-m", "pip", "install", "--no-build-isolation", "--no-index", "--no-cache-dir",
                    "--disable-pip-version-check", source], check=True, env=env)
    probe = ("import afg, importlib.metadata as md; m = md.metadata('afg'); "
             "print(afg.__version__, md.version('afg'), m['License'], afg.__file__, afg.Rule('ttt3r').spec)")
    with tempfile.TemporaryDirectory() as elsewhere:
        out = subprocess.run([python, "-c", probe], check=True, env=env, cwd=elsewhere, capture_output=True,
                             text=True).stdout.split()
    print("import afg outside the checkout:", *out)
    version, dist_version, license_, path, spec = out
    site = os.path.realpath(os.path.join(venv, "lib"))
    ok = True
    for what, got, want in [("afg.__version__", version, expected),
                            ("the distribution's version", dist_version, expected),
                            ("License", license_, "Apache-2.0"), ("Rule('ttt3r').spec", spec, "ttt3r")]:
        if got != want:
            print(f"FAILED: {what}: expected {want}, got {got}")
            ok = False
    if not os.path.realpath(path).startswith(site + os.sep):
        print(f"FAILED: afg was imported from {path}, expected the venv's site-packages under {site}")
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
