# Pure image processing: OpenCV only. No files, devices, SQL or clocks.
add_library(capwatch_pipeline STATIC
  src/geometry.cpp
  src/stitch.cpp
  src/segment.cpp
  src/overlay.cpp
  src/assignment.cpp
  src/track.cpp
)
target_include_directories(capwatch_pipeline PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(capwatch_pipeline PUBLIC capwatch::opencv PRIVATE capwatch_warnings)
add_library(capwatch::pipeline ALIAS capwatch_pipeline)
