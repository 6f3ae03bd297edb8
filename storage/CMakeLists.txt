# Files on disk: capture sets, scan exports, and (later) the growth database.
add_library(capwatch_storage STATIC
  src/yaml_fields.cpp
  src/capture_set.cpp
  src/atomic_dir.cpp
  src/image_files.cpp
  src/scan_export.cpp
  src/growth_db.cpp
  src/growth_db_outbox.cpp
  src/farm_db.cpp
  src/retention.cpp
  src/crash_point.cpp
  src/growth_db_runs.cpp
  src/export_recovery.cpp
)
target_include_directories(capwatch_storage PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(capwatch_storage
  PUBLIC capwatch::opencv capwatch::yaml
  PRIVATE nlohmann_json::nlohmann_json SQLite::SQLite3 PkgConfig::libpq capwatch_warnings)
add_library(capwatch::storage ALIAS capwatch_storage)
