# Cross-compiling for 64-bit ARM Linux with Debian's g++-aarch64-linux-gnu; ctest runs the binaries under
# qemu-aarch64 with the target's libraries from /usr/aarch64-linux-gnu (Debian qemu-user).
#   cmake -S . -B <dir> -DCMAKE_TOOLCHAIN_FILE=cmake/aarch64-linux-gnu.cmake -DAFG_NATIVE=OFF ...
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE BOTH)
# doctest and Eigen are header-only: their (architecture-independent) CMake packages are the host's.
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE BOTH)
find_program(AFG_QEMU_AARCH64 qemu-aarch64 REQUIRED)
set(CMAKE_CROSSCOMPILING_EMULATOR ${AFG_QEMU_AARCH64} -L /usr/aarch64-linux-gnu)
