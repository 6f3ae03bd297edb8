# capwatch: an edge daemon that watches a mushroom bed grow.
# CMake 3.22 is what Ubuntu 22.04 / JetPack 6 ship; do not require more.
cmake_minimum_required(VERSION 3.22)
project(capwatch VERSION 0.1.0 LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(CAPWATCH_WERROR "Treat compiler warnings as errors" OFF)
option(CAPWATCH_BUILD_TESTS "Build the unit and integration tests" ON)
# libFuzzer harnesses (tests/fuzz/) with clang: everything is built with
# coverage for the fuzzer and ASan/UBSan (`make fuzz`).
option(CAPWATCH_FUZZ "Build the libFuzzer harnesses (clang)" OFF)
if(CAPWATCH_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=address,undefined)
endif()

# GCC sanitizers for the whole tree: `make test SANITIZE=address,undefined`
# builds into build-san-address-undefined and runs every test there;
# SANITIZE=thread does the same with ThreadSanitizer. The system libraries
# (OpenCV, SQLite, yaml-cpp) stay uninstrumented.
set(CAPWATCH_SANITIZE "" CACHE STRING "Comma-separated GCC sanitizers (address,undefined or thread)")
if(CAPWATCH_SANITIZE)
  if(CAPWATCH_FUZZ)
    message(FATAL_ERROR "CAPWATCH_SANITIZE and CAPWATCH_FUZZ are separate builds")
  endif()
  add_compile_options(-fsanitize=${CAPWATCH_SANITIZE} -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=${CAPWATCH_SANITIZE})
  if(CAPWATCH_SANITIZE MATCHES "undefined")
    # A UB report is a failure, not a line in the log.
    add_compile_options(-fno-sanitize-recover=undefined)
  endif()
endif()

# Every target gets the same warning set; third-party headers come in as
# SYSTEM includes through their imported targets, so they do not trip it.
add_library(capwatch_warnings INTERFACE)
target_compile_options(capwatch_warnings INTERFACE -Wall -Wextra -Wshadow -Wnon-virtual-dtor
                                                   -Wold-style-cast -Wcast-align -Wpedantic)
# GCC 12 warns -Wrestrict on "text" + std::to_string(n) inside libstdc++
# itself (GCC bug 105651, fixed in 13): a false positive, not our code.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_GREATER_EQUAL 12
   AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  target_compile_options(capwatch_warnings INTERFACE -Wno-restrict)
endif()
# GCC's instrumentation defeats its flow analysis: -Wmaybe-uninitialized
# then fires inside libstdc++'s <regex> (its manual warns of false
# positives under -fsanitize).
if(CAPWATCH_SANITIZE)
  target_compile_options(capwatch_warnings INTERFACE -Wno-maybe-uninitialized)
endif()
if(CAPWATCH_WERROR)
  target_compile_options(capwatch_warnings INTERFACE -Werror)
endif()

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d videoio)
find_package(spdlog REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(Threads REQUIRED)
# libgpiod v1 (1.6 on Debian 12 and Ubuntu 22.04) and libusb-1.0 ship no
# CMake package; pkg-config finds them (in the sysroot, when cross building).
find_package(PkgConfig REQUIRED)
pkg_check_modules(gpiod REQUIRED IMPORTED_TARGET libgpiod<2)
pkg_check_modules(libusb REQUIRED IMPORTED_TARGET libusb-1.0)
pkg_check_modules(libsystemd REQUIRED IMPORTED_TARGET libsystemd)
pkg_check_modules(httplib REQUIRED IMPORTED_TARGET cpp-httplib)
# MQTT out of every room (libmosquitto 2.0) and the farm's PostgreSQL (libpq).
pkg_check_modules(mosquitto REQUIRED IMPORTED_TARGET libmosquitto)
pkg_check_modules(libpq REQUIRED IMPORTED_TARGET libpq)

# yaml-cpp 0.7 exports the target `yaml-cpp` without a namespace and without
# include directories on some distributions; normalise it once here.
if(NOT TARGET capwatch::yaml)
  add_library(capwatch_yaml INTERFACE)
  target_link_libraries(capwatch_yaml INTERFACE yaml-cpp)
  if(YAML_CPP_INCLUDE_DIR)
    target_include_directories(capwatch_yaml SYSTEM INTERFACE ${YAML_CPP_INCLUDE_DIR})
  endif()
  add_library(capwatch::yaml ALIAS capwatch_yaml)
endif()

add_library(capwatch_opencv INTERFACE)
target_include_directories(capwatch_opencv SYSTEM INTERFACE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(capwatch_opencv INTERFACE opencv_core opencv_imgproc opencv_imgcodecs)
add_library(capwatch::opencv ALIAS capwatch_opencv)

# Dependencies point one way: daemon -> drivers, pipeline, storage. The three
# libraries link nothing of each other, so a wrong include fails to build.
add_subdirectory(pipeline)
add_subdirectory(storage)
add_subdirectory(drivers)
add_subdirectory(daemon)

if(CAPWATCH_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# --- installation and the .deb -------------------------------------------------
# `cmake --install build` (prefix /usr) and `cpack` put the binaries, the
# unit, the udev rules, sysusers/tmpfiles entries and the example config
# where a Debian system expects them; a Jetson installs with
# `apt install ./capwatch_*.deb`.
include(GNUInstallDirs)
install(TARGETS capwatch capwatchd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES systemd/capwatchd.service systemd/capwatch-farm.service DESTINATION lib/systemd/system)
install(FILES systemd/99-capwatch.rules DESTINATION lib/udev/rules.d)
install(FILES systemd/capwatch.sysusers DESTINATION lib/sysusers.d RENAME capwatch.conf)
install(FILES systemd/capwatch.tmpfiles DESTINATION lib/tmpfiles.d RENAME capwatch.conf)
# /etc whatever the prefix: the unit reads /etc/capwatch/capwatch.yaml.
install(FILES config/capwatch.yaml config/farm.yaml DESTINATION /etc/capwatch)
install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME capwatch)
set(CPACK_PACKAGE_CONTACT "capwatch maintainers <capwatch@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "watches a bed of button mushrooms grow: rail, ZED Mini, growth database")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
# The config is the grower's once installed (conffiles): an upgrade keeps it.
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${PROJECT_SOURCE_DIR}/cross/deb/postinst ${PROJECT_SOURCE_DIR}/cross/deb/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
if(CMAKE_CROSSCOMPILING)
  set(CPACK_DEBIAN_PACKAGE_ARCHITECTURE arm64)
endif()
# The shared libraries' packages, as dpkg-shlibdeps finds them (the host's
# dpkg database knows the native ones; the arm64 list is written out).
if(NOT CMAKE_CROSSCOMPILING)
  set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
else()
  # Debian 12 arm64, what the cross build's sysroot holds (JetPack's Ubuntu
  # 22.04 names its OpenCV and spdlog packages differently: build there).
  set(CPACK_DEBIAN_PACKAGE_DEPENDS "libc6 (>= 2.35), libstdc++6 (>= 11), libgcc-s1, libfmt9, libspdlog1.10-fmt9, libopencv-calib3d406, libopencv-videoio406, libopencv-imgcodecs406, libopencv-imgproc406, libopencv-core406, libyaml-cpp0.7, libsqlite3-0, libgpiod2, libusb-1.0-0, libsystemd0, libmosquitto1, libpq5")
endif()
include(CPack)
