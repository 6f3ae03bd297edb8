# Cross-compiling capwatch for the Jetson Orin Nano (aarch64).
#
#   cmake -S . -B build-aarch64 -DCMAKE_TOOLCHAIN_FILE=cross/aarch64-linux-gnu.cmake \
#         -DCAPWATCH_SYSROOT=/path/to/sysroot
#
# The sysroot is either the Debian 12 arm64 tree of cross/make-sysroot.sh
# (CI; binaries run under qemu and on Debian, not on JetPack, whose library
# sonames differ) or a copy of the Jetson's own /usr and /lib (see README).
# GCC 11 is the compiler JetPack 6 ships, so this build also proves the code
# still compiles with it.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

set(CAPWATCH_SYSROOT "$ENV{CAPWATCH_SYSROOT}" CACHE PATH "aarch64 sysroot")
if(NOT CAPWATCH_SYSROOT OR NOT EXISTS "${CAPWATCH_SYSROOT}/usr/include")
  message(FATAL_ERROR "CAPWATCH_SYSROOT='${CAPWATCH_SYSROOT}' is not a sysroot (no usr/include); "
                      "build one with cross/make-sysroot.sh")
endif()
# try_compile projects load this file again: hand them the sysroot.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES CAPWATCH_SYSROOT)

set(CAPWATCH_CROSS_PREFIX aarch64-linux-gnu- CACHE STRING "cross compiler prefix")
set(CAPWATCH_CROSS_SUFFIX -11 CACHE STRING "cross compiler version suffix")
set(CMAKE_C_COMPILER ${CAPWATCH_CROSS_PREFIX}gcc${CAPWATCH_CROSS_SUFFIX})
set(CMAKE_CXX_COMPILER ${CAPWATCH_CROSS_PREFIX}g++${CAPWATCH_CROSS_SUFFIX})
set(CMAKE_SYSROOT "${CAPWATCH_SYSROOT}")
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)

# Orin's cores; tuning lives here, not in CMakeLists.txt, so a native build
# elsewhere is not tied to this CPU.
set(CMAKE_C_FLAGS_INIT "-mcpu=cortex-a78ae")
set(CMAKE_CXX_FLAGS_INIT "-mcpu=cortex-a78ae")

set(CMAKE_FIND_ROOT_PATH "${CAPWATCH_SYSROOT}")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)

# Libraries in the sysroot find their own dependencies there at link time.
set(CMAKE_EXE_LINKER_FLAGS_INIT
    "-Wl,-rpath-link,${CAPWATCH_SYSROOT}/usr/lib/aarch64-linux-gnu -Wl,-rpath-link,${CAPWATCH_SYSROOT}/lib/aarch64-linux-gnu")

set(ENV{PKG_CONFIG_SYSROOT_DIR} "${CAPWATCH_SYSROOT}")
set(ENV{PKG_CONFIG_LIBDIR} "${CAPWATCH_SYSROOT}/usr/lib/aarch64-linux-gnu/pkgconfig:${CAPWATCH_SYSROOT}/usr/share/pkgconfig")

# Tests and test discovery run the arm64 binaries under qemu.
find_program(CAPWATCH_QEMU NAMES qemu-aarch64-static qemu-aarch64)
if(CAPWATCH_QEMU)
  set(CMAKE_CROSSCOMPILING_EMULATOR "${CAPWATCH_QEMU};-L;${CAPWATCH_SYSROOT}")
endif()
