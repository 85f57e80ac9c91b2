"""The build backend's CMake step for `pip install .` (pyproject.toml): the extension `afg` and, where libtorch-dev is
found, its torch reader `_afg_torch` (python/CMakeLists.txt), built by the project's CMake and copied into the wheel.

Environment:
  AFG_CMAKE_BUILD_DIR      the CMake build folder (default build/pip in the checkout); configured with the options
                           below when it has no CMakeCache.txt yet, else used as it is
  CMAKE_ARGS               more configure options, e.g. "-DAFG_ENABLE_CUDA=OFF" (CUDA is on where nvcc is found)
  CMAKE_GENERATOR, CMAKE_CXX_COMPILER_LAUNCHER, CMAKE_BUILD_PARALLEL_LEVEL   as CMake reads them
"""
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
BUILD = Path(os.environ.get("AFG_CMAKE_BUILD_DIR") or ROOT / "build" / "pip").resolve()


def version():
    """The one version: project(afg VERSION x.y.z) of CMakeLists.txt."""
    m = re.search(r"^project\(afg VERSION ([0-9][0-9.]*)", (ROOT / "CMakeLists.txt").read_text(), re.M)
    if not m:
        raise RuntimeError("setup.py: CMakeLists.txt: expected a line 'project(afg VERSION x.y.z ...', found none")
    return m.group(1)


class CMakeBuild(build_ext):
    def run(self):
        if not (BUILD / "CMakeCache.txt").exists():
            configure = ["-DCMAKE_BUILD_TYPE=Release", f"-DPython3_EXECUTABLE={sys.executable}",
                         "-DAFG_BUILD_PYTHON=ON", "-DAFG_BUILD_TESTS=OFF", "-DAFG_BUILD_BENCH=OFF",
                         "-DAFG_BUILD_EXAMPLES=OFF", "-DAFG_INSTALL=OFF"]
            if "CMAKE_GENERATOR" not in os.environ and shutil.which("ninja"):
                configure += ["-G", "Ninja"]
            configure += shlex.split(os.environ.get("CMAKE_ARGS", ""))
            subprocess.check_call(["cmake", "-S", str(ROOT), "-B", str(BUILD), *configure])
        build = ["cmake", "--build", str(BUILD), "--target", "afg_python"]
        if "CMAKE_BUILD_PARALLEL_LEVEL" not in os.environ:
            build += ["-j", str(os.cpu_count() or 1)]
        subprocess.check_call(build)
        # python/CMakeLists.txt lists the module files the target built, one a line
        built = (BUILD / "python" / "afg_python_files.txt").read_text().split()
        by_name = {Path(f).name.split(".")[0]: Path(f) for f in built}
        self.extensions = [e for e in self.extensions if e.name in by_name]
        for ext in self.extensions:
            dest = Path(self.get_ext_fullpath(ext.name))
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(by_name[ext.name], dest)


(BUILD / "setuptools").mkdir(parents=True, exist_ok=True)
setup(
    version=version(),
    ext_modules=[Extension("afg", sources=[]), Extension("_afg_torch", sources=[])],
    cmdclass={"build_ext": CMakeBuild},
    options={"build": {"build_base": str(BUILD / "setuptools")}, "egg_info": {"egg_base": str(BUILD / "setuptools")}},
)
