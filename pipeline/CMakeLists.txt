# Pure image processing: OpenCV only. No files, devices, SQL or clocks.
add_library(capwatch_pipeline STATIC
  src/geometry.cpp
  src/stitch/stitch.cpp
  src/stitch/grid.cpp
  src/stitch/match.cpp
  src/stitch/masked_match.cpp
  src/stitch/rig.cpp
  src/stitch/rims.cpp
  src/segment/segment.cpp
  src/segment/labels.cpp
  src/segment/unmeasured.cpp
  src/segment/far_side.cpp
  src/segment/cap_top.cpp
  src/segment/shading.cpp
  src/segment/paper.cpp
  src/segment/flood.cpp
  src/segment/temporal.cpp
  src/segment/measure.cpp
  src/overlay.cpp
  src/assignment.cpp
  src/track.cpp
)
target_include_directories(capwatch_pipeline PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(capwatch_pipeline PUBLIC capwatch::opencv PRIVATE capwatch_warnings)
add_library(capwatch::pipeline ALIAS capwatch_pipeline)
