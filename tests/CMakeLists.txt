# Unit and integration tests (Catch2 v2), each TEST_CASE a ctest test.
#
# Tags: [sim] renders simulated frames (seconds each; too slow under qemu, so
# the cross-test run leaves them out), [slow] runs many scans, [cli] runs the
# capwatch binary as a process (left out under emulation too).
find_package(Catch2 2 REQUIRED)
include(Catch)

# Our own main: Catch2WithMain is not dependable on Ubuntu 22.04's package.
add_library(capwatch_catch_main STATIC catch_main.cpp)
target_link_libraries(capwatch_catch_main PUBLIC Catch2::Catch2)

set(CAPWATCH_TEST_SPEC "")
if(CMAKE_CROSSCOMPILING)
  set(CAPWATCH_TEST_SPEC "~[sim]~[cli]")
endif()

# Under ThreadSanitizer every test (and the capwatchd it starts) reads the
# suppressions for the uninstrumented system libraries.
set(CAPWATCH_TEST_PROPERTIES TIMEOUT 900)
if(CAPWATCH_SANITIZE MATCHES "thread")
  list(APPEND CAPWATCH_TEST_PROPERTIES ENVIRONMENT
       "TSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/sanitizers/tsan.supp")
endif()

# capwatch_add_test(NAME SOURCES a.cpp b.cpp LIBS lib...)
function(capwatch_add_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  # ctest splits a discovered test name at ';', and each half then matches
  # no test and "passes": refuse such names outright.
  foreach(src ${T_SOURCES})
    file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/${src} bad REGEX "TEST_CASE\\(\"[^\"]*;")
    if(bad)
      message(FATAL_ERROR "${src}: a TEST_CASE name holds ';', which ctest splits into tests that run nothing")
    endif()
  endforeach()
  add_executable(${name} ${T_SOURCES})
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  target_link_libraries(${name} PRIVATE capwatch_catch_main capwatch_warnings ${T_LIBS})
  target_compile_definitions(${name} PRIVATE
    CAPWATCH_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    CAPWATCH_CLI="$<TARGET_FILE:capwatch>"
    CAPWATCH_DAEMON="$<TARGET_FILE:capwatchd>")
  catch_discover_tests(${name} TEST_PREFIX "${name}: " TEST_SPEC ${CAPWATCH_TEST_SPEC}
                       PROPERTIES ${CAPWATCH_TEST_PROPERTIES})
endfunction()

capwatch_add_test(test_storage
  SOURCES storage/test_yaml_fields.cpp storage/test_capture_set.cpp storage/test_scan_export.cpp
          storage/test_growth_db.cpp storage/test_outbox.cpp storage/test_retention.cpp storage/test_runs.cpp
  LIBS capwatch::storage nlohmann_json::nlohmann_json SQLite::SQLite3)
capwatch_add_test(test_pipeline
  SOURCES pipeline/test_stitch_stages.cpp pipeline/test_stitch_plane.cpp pipeline/test_rig_solve.cpp pipeline/test_segment_stages.cpp pipeline/test_shading.cpp
          pipeline/test_segment_input.cpp pipeline/test_track.cpp
  LIBS capwatch::pipeline)
capwatch_add_test(test_drivers
  SOURCES drivers/test_bed_model.cpp drivers/test_renderer.cpp drivers/test_ray_marcher.cpp drivers/test_grbl_protocol.cpp
          drivers/test_serial_port.cpp drivers/test_grbl_rail.cpp drivers/test_gpio.cpp drivers/test_usb.cpp
          drivers/test_zed_camera.cpp drivers/test_disparity_repair.cpp
  LIBS capwatch::drivers)
capwatch_add_test(test_daemon
  SOURCES daemon/test_config.cpp daemon/test_time_text.cpp daemon/test_evaluate.cpp daemon/test_growth.cpp
          daemon/test_capture.cpp daemon/test_schedule.cpp daemon/test_ordered_worker.cpp
          daemon/test_mqtt_messages.cpp
  LIBS capwatch_app)
capwatch_add_test(test_integration
  SOURCES integration/test_stitch_accuracy.cpp integration/test_rig_variation.cpp integration/test_missing_depth.cpp integration/test_segment_accuracy.cpp
          integration/test_tracking_accuracy.cpp integration/test_cli.cpp
          integration/test_daemon.cpp integration/test_http_api.cpp integration/test_crash.cpp
          integration/test_disk_full.cpp integration/test_clock.cpp integration/test_power_cut.cpp
  LIBS capwatch_app SQLite::SQLite3)
add_dependencies(test_integration capwatch capwatchd)
# The power-cut model's shim, preloaded into capwatchd (support/powercut.h).
add_library(capwatch_powercut_shim MODULE shims/unsynced_loss.cpp)
target_link_libraries(capwatch_powercut_shim PRIVATE capwatch_warnings ${CMAKE_DL_LIBS})
target_compile_definitions(test_integration PRIVATE CAPWATCH_POWERCUT_SHIM="$<TARGET_FILE:capwatch_powercut_shim>")
add_dependencies(test_integration capwatch_powercut_shim)
# A small file system without a mount (test_disk_full.cpp).
add_library(capwatch_smalldisk_shim MODULE shims/small_disk.cpp)
target_include_directories(capwatch_smalldisk_shim PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(capwatch_smalldisk_shim PRIVATE capwatch_warnings ${CMAKE_DL_LIBS})
target_compile_definitions(test_integration PRIVATE CAPWATCH_SMALLDISK_SHIM="$<TARGET_FILE:capwatch_smalldisk_shim>")
add_dependencies(test_integration capwatch_smalldisk_shim)

# MQTT against a real Mosquitto that each test starts on a loopback port, and
# the farm's store in a throwaway PostgreSQL cluster. Both need the broker or
# the database server on the build machine, so the emulated cross-test run
# leaves them out (what they test is not architecture-specific).
if(NOT CMAKE_CROSSCOMPILING)
  capwatch_add_test(test_mqtt SOURCES mqtt/test_mqtt_link.cpp mqtt/test_daemon_mqtt.cpp LIBS capwatch_app)
  add_dependencies(test_mqtt capwatchd)
  # One ctest entry: pg_virtualenv makes the cluster once (seconds) for all
  # the [postgres] cases.
  add_executable(test_farm mqtt/test_farm.cpp)
  target_include_directories(test_farm PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  target_link_libraries(test_farm PRIVATE capwatch_catch_main capwatch_warnings capwatch_app PkgConfig::libpq)
  target_compile_definitions(test_farm PRIVATE CAPWATCH_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                             CAPWATCH_CLI="$<TARGET_FILE:capwatch>" CAPWATCH_DAEMON="$<TARGET_FILE:capwatchd>")
  add_dependencies(test_farm capwatch)
  add_test(NAME "farm: PostgreSQL ingest, plan, rooms and history, in a throwaway cluster (pg_virtualenv)"
           COMMAND pg_virtualenv $<TARGET_FILE:test_farm> "[postgres]")
  set_tests_properties("farm: PostgreSQL ingest, plan, rooms and history, in a throwaway cluster (pg_virtualenv)"
                       PROPERTIES TIMEOUT 600)
endif()

# The systemd unit, checked by systemd itself (CI runs no systemd as PID 1;
# systemd-analyze verify needs none).
if(NOT CMAKE_CROSSCOMPILING)
  add_test(NAME "systemd: capwatchd.service verifies"
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/systemd/verify-unit.sh
                   ${PROJECT_SOURCE_DIR}/systemd/capwatchd.service $<TARGET_FILE:capwatchd>)
  add_test(NAME "systemd: capwatch-farm.service verifies"
           COMMAND sh -c "w=$(mktemp -d) && sed \"s|/usr/bin/capwatch |$1 |\" \"$2\" > $w/capwatch-farm.service && out=$(systemd-analyze verify $w/capwatch-farm.service 2>&1); rc=$?; rm -rf $w; echo \"$out\"; [ $rc -eq 0 ] && ! echo \"$out\" | grep -q capwatch-farm.service"
                   sh $<TARGET_FILE:capwatch> ${PROJECT_SOURCE_DIR}/systemd/capwatch-farm.service)
  # The bench runs through (its figures are make bench's, not a test's):
  # two scans, so each follows a stored warm-up scan in one database.
  add_test(NAME "bench: capwatch-bench runs through two scans of a scenario"
           COMMAND sh -c "out=$(\"$1\" --runs 1 --scans 2 --scenario default) && printf '%s\\n' \"$out\" | grep -q 'one scan end to end'"
                   sh $<TARGET_FILE:capwatch-bench>)
  set_tests_properties("bench: capwatch-bench runs through two scans of a scenario" PROPERTIES TIMEOUT 300)
  add_test(NAME "package: cmake --install and the .deb"
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/systemd/package.sh ${PROJECT_BINARY_DIR})
  # The public SQL views, through the README's own sqlite3 and pandas examples.
  add_test(NAME "sql: the README's queries on the public views agree with the CLI"
           COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/sql/readme_queries.py ${PROJECT_BINARY_DIR})
  set_tests_properties("sql: the README's queries on the public views agree with the CLI" PROPERTIES TIMEOUT 300)
  # The install script's check that decides whether the browser test may skip.
  add_test(NAME "ci: install-deps --check: a browser package Debian ships but is missing is an error, not a skip"
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/ci/install-deps-check.sh)
  # The web page in headless Chromium; skipped (77) only where the
  # distribution packages no chromium, chromium-driver or python3-selenium
  # (Ubuntu 22.04); missing where it does, it fails.
  add_test(NAME "web: page, overlay, cap click and growth chart in headless Chromium"
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/web/page-test.sh ${PROJECT_BINARY_DIR})
  set_tests_properties("web: page, overlay, cap click and growth chart in headless Chromium"
                       PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)
endif()

# Fuzz harnesses (fuzz/fuzz_<name>.cpp, libFuzzer's LLVMFuzzerTestOneInput).
# With CAPWATCH_FUZZ=ON (clang; `make fuzz`) each is a libFuzzer binary;
# otherwise each is linked with replay_main.cpp and ctest runs it over its
# seed corpus and the crashes found so far (fuzz/corpus/<name>/).
foreach(fuzzer grbl config capture_set api)
  if(CAPWATCH_FUZZ)
    add_executable(fuzz_${fuzzer} fuzz/fuzz_${fuzzer}.cpp)
    target_link_options(fuzz_${fuzzer} PRIVATE -fsanitize=fuzzer)
  else()
    add_executable(fuzz_${fuzzer} fuzz/fuzz_${fuzzer}.cpp fuzz/replay_main.cpp)
    add_test(NAME "fuzz: the ${fuzzer} harness replays its corpus without a crash"
             COMMAND fuzz_${fuzzer} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/${fuzzer})
  endif()
  target_link_libraries(fuzz_${fuzzer} PRIVATE capwatch_app capwatch_warnings)
endforeach()
