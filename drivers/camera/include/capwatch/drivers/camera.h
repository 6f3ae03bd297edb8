#pragma once
// The RGB-D camera. Frames are immutable values behind shared_ptr<const>:
// no consumer ever holds a view into a buffer a capture thread rewrites.
//
// Backends, chosen by name through make_camera():
//   zed     a ZED Mini over UVC without the vendor SDK (zed_camera.h):
//           side-by-side stereo, factory calibration, SGBM depth
//   replay  the frames of a recorded capture set, in rail order
//   sim     the simulated bed rendered from the rail's position

#include <opencv2/core.hpp>

#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace capwatch::sim {
class BedModel;
struct SimCamera;
} // namespace capwatch::sim

namespace capwatch::drivers {

struct CameraFrame {
    cv::Mat bgr;                  // CV_8UC3, the rectified left image
    cv::Mat depth;                // CV_16UC1 in depth_unit_mm, 0 = no depth
    double depth_unit_mm = 0.1;
    double fx = 0, fy = 0, cx = 0, cy = 0; // of the rectified left image, px
    uint64_t frame_id = 0;        // counts up per camera from 1
    std::chrono::steady_clock::time_point steady_time;
    std::chrono::system_clock::time_point wall_time;
    std::string camera_serial;
};
using FramePtr = std::shared_ptr<const CameraFrame>;

class CameraError : public std::runtime_error {
public:
    enum class Kind { Open, Timeout, BadFrame, Lost };
    CameraError(Kind kind, const std::string& what) : std::runtime_error(what), m_kind(kind) {}
    Kind kind() const { return m_kind; }

private:
    Kind m_kind;
};

class Camera {
public:
    virtual ~Camera() = default;
    virtual void open() = 0;
    // A frame exposed after this call, at rail position `rail_mm` (the sim
    // renders there; replay picks the recorded frame there). Throws
    // CameraError: Timeout, BadFrame (wrong size, black), Lost (after the
    // configured failures, recovery included).
    virtual FramePtr grab(double rail_mm, std::chrono::milliseconds timeout) = 0;
    virtual std::string describe() const = 0;
};

// A recorded frame, as the replay source hands it over.
struct RecordedFrame {
    cv::Mat bgr;
    cv::Mat depth;                // CV_16UC1
    double depth_unit_mm = 0.1;
};

// The zed backend's stereo (StereoDepth in zed_camera.h).
struct StereoOptions {
    double min_depth_mm = 450, max_depth_mm = 1100; // the disparity search covers this
    double casing_distance_mm = 749;                // camera.height_mm: converts the size below to pixels
    double specular_fill_radius_mm = 15;            // highlight pits up to twice this wide are refilled; 0: off
    // A match needs this much texture along the rows (RMS horizontal grey
    // step over 5x5, 8-bit levels per pixel): the ZED SDK's texture
    // confidence. A bin's cross rim is a bright band along the epipolar
    // lines with nothing to match along them. 0: off.
    double min_texture_dn = 1.5;
};

struct CameraOptions {
    // zed
    std::string device;           // /dev/videoN, "auto" (by USB id), or a video / image sequence
    std::string calibration_file; // SN<serial>.conf (zed-open-capture's format)
    std::string serial;           // auto: the camera's serial number, empty = any ZED
    int width = 1280, height = 720; // per eye
    double fps = 15;
    int exposure = -1, gain = -1; // fixed V4L2 values when >= 0 (the panel is the only light)
    StereoOptions stereo;
    int stale_frames = 2;         // frames dropped after a grab request (exposed before it)
    int max_failures = 3;         // failed grabs, recovery included, before "camera lost"
    double depth_unit_mm = 0.1;
    // replay: the frame recorded nearest `rail_mm` in the current scan
    std::function<std::optional<RecordedFrame>(double rail_mm)> replay_source;
    // sim: the bed and the camera to render it with, and the bed's clock (h)
    const sim::BedModel* sim_model = nullptr;
    std::shared_ptr<const sim::SimCamera> sim_camera;
    std::function<double()> sim_bed_time_h;
    std::function<int()> sim_scan_index;
    // sim faults, as SITL injects them: the n-th grab (1-based, over the
    // camera's life; 0 never) stalls this long before its frame, or times
    // out when that is longer than the grab's timeout.
    int sim_stall_grab = 0;
    double sim_stall_s = 0;
};

std::unique_ptr<Camera> make_camera(const std::string& backend, const CameraOptions& options);
std::vector<std::string> camera_backends();

// A frame is usable: the expected size, not black (the panel off, a lens
// cap), depth of the same size. Throws CameraError::BadFrame saying which.
void check_frame(const CameraFrame& frame, int width, int height, const std::string& source);

} // namespace capwatch::drivers
