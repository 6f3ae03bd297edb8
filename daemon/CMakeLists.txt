# Wiring: config parsing, conversions between the libraries' value types,
# and the command-line front end. The only place that knows every part.
# Grouped by room: common/ is what every program shares (config, devices,
# one scan's processing and storage, the database's views), service/ is
# capwatchd, cli/ the capwatch commands, tools/ the bench and evaluation.
add_library(capwatch_app STATIC
  src/common/allocator.cpp
  src/common/clock.cpp
  src/common/config.cpp
  src/common/convert.cpp
  src/common/growth.cpp
  src/common/hardware.cpp
  src/common/process_scan.cpp
  src/common/scan_store.cpp
  src/common/sim_scan.cpp
  src/common/stitch_report.cpp
  src/common/time_text.cpp
  src/common/views.cpp
  src/mqtt/client.cpp
  src/mqtt/messages.cpp
  src/mqtt/publisher.cpp
  src/service/capture.cpp
  src/service/schedule.cpp
  src/service/notify.cpp
  src/service/scan_daemon.cpp
  src/service/http_api.cpp
  src/service/ordered_worker.cpp
  src/cli/commands.cpp
  src/cli/db_commands.cpp
  src/cli/hw_commands.cpp
  src/cli/serve_command.cpp
  src/cli/farm_command.cpp
  src/farm/ingest.cpp
  src/tools/evaluate.cpp
  src/tools/stitch_check.cpp
  src/tools/generalise.cpp
)
target_include_directories(capwatch_app PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_definitions(capwatch_app PRIVATE
  CAPWATCH_VERSION="${PROJECT_VERSION}"
  CAPWATCH_SOURCE_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")
target_link_libraries(capwatch_app
  PUBLIC capwatch::pipeline capwatch::storage capwatch::drivers spdlog::spdlog
         nlohmann_json::nlohmann_json Threads::Threads PkgConfig::libsystemd PkgConfig::httplib
         PkgConfig::mosquitto
  PRIVATE capwatch_warnings)

# config/sim.yaml is the embedded default, so `capwatch` runs from any
# directory without a config file.
file(READ ${PROJECT_SOURCE_DIR}/config/sim.yaml CAPWATCH_SIM_YAML)
# Re-run configure when it changes, so the embedded copy is never stale.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/config/sim.yaml)
configure_file(src/common/embedded_config.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/embedded_config.cpp @ONLY)
target_sources(capwatch_app PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/embedded_config.cpp)

# The web page is one static file, embedded the same way: nothing to install
# beside the binary, and no build step for the page itself.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/web/index.html CAPWATCH_INDEX_HTML)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/web/index.html)
configure_file(src/common/embedded_web.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/embedded_web.cpp @ONLY)
target_sources(capwatch_app PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/embedded_web.cpp)

add_executable(capwatch src/cli/main.cpp)
target_link_libraries(capwatch PRIVATE capwatch_app CLI11::CLI11 capwatch_warnings)
target_compile_definitions(capwatch PRIVATE CAPWATCH_VERSION_TEXT="${PROJECT_VERSION}")
set_target_properties(capwatch PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

add_executable(capwatch-bench src/tools/bench_main.cpp)
target_link_libraries(capwatch-bench PRIVATE capwatch_app CLI11::CLI11 capwatch_warnings)
set_target_properties(capwatch-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

add_executable(capwatchd src/service/capwatchd.cpp)
target_link_libraries(capwatchd PRIVATE capwatch_app CLI11::CLI11 capwatch_warnings)
set_target_properties(capwatchd PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})

add_executable(capwatch-farm-bench src/tools/farm_bench.cpp)
target_link_libraries(capwatch-farm-bench PRIVATE capwatch_app CLI11::CLI11 PkgConfig::libpq capwatch_warnings)
set_target_properties(capwatch-farm-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
