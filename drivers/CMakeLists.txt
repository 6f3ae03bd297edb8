# The hardware edge. One folder per device kind; sim/ is the simulated bed
# that stands in for the growing room (and later backs the sim camera/rail).
add_library(capwatch_drivers STATIC
  sim/src/bed_model.cpp
  sim/src/noise.cpp
  sim/src/rasterizer.cpp
  sim/src/renderer.cpp
  sim/src/ground_truth.cpp
)
target_include_directories(capwatch_drivers PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/sim/include)
target_link_libraries(capwatch_drivers PUBLIC capwatch::opencv PRIVATE capwatch_warnings)
add_library(capwatch::drivers ALIAS capwatch_drivers)
