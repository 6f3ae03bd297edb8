# The hardware edge. One folder per device kind, each a small interface with
# real backends and a simulated one; sim/ is the simulated bed that stands in
# for the growing room (and backs the sim camera).
add_library(capwatch_drivers STATIC
  sim/src/bed_model.cpp
  sim/src/noise.cpp
  sim/src/rasterizer.cpp
  sim/src/renderer.cpp
  sim/src/ray_marcher.cpp
  sim/src/ground_truth.cpp
  serial/src/serial_port.cpp
  rail/src/grbl_protocol.cpp
  rail/src/grbl_rail.cpp
  rail/src/grbl_sim.cpp
  rail/src/rail.cpp
  gpio/src/gpio.cpp
  usb/src/usb.cpp
  camera/src/camera.cpp
  camera/src/zed_camera.cpp
  camera/src/disparity_repair.cpp
)
target_include_directories(capwatch_drivers PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/common/include
  ${CMAKE_CURRENT_SOURCE_DIR}/sim/include
  ${CMAKE_CURRENT_SOURCE_DIR}/serial/include
  ${CMAKE_CURRENT_SOURCE_DIR}/rail/include
  ${CMAKE_CURRENT_SOURCE_DIR}/gpio/include
  ${CMAKE_CURRENT_SOURCE_DIR}/usb/include
  ${CMAKE_CURRENT_SOURCE_DIR}/camera/include)
target_link_libraries(capwatch_drivers
  PUBLIC capwatch::opencv opencv_calib3d opencv_videoio Threads::Threads
  PRIVATE capwatch_warnings PkgConfig::gpiod PkgConfig::libusb)
add_library(capwatch::drivers ALIAS capwatch_drivers)
