#pragma once
// A ZED Mini without the vendor SDK, the way stereolabs/zed-open-capture
// does it: the camera is a UVC device streaming both eyes side by side
// (2560x720 YUYV for HD720). We split the eyes, rectify them with the
// factory calibration file (SN<serial>.conf, loaded from disk, never
// downloaded at run time), match them with OpenCV's StereoSGBM and turn
// disparity into depth in the rectified left frame.
//
// The device may also be a video file or an image sequence
// ("dir/sbs_%02d.png") that OpenCV opens in place of /dev/videoN: then each
// grab reads the next frame, which is how the tests drive this exact code
// with rendered stereo pairs.

#include "capwatch/drivers/camera.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/videoio.hpp>

#include <atomic>
#include <condition_variable>
#include <filesystem>
#include <mutex>
#include <thread>

namespace capwatch::drivers {

struct ZedEye {
    double fx = 0, fy = 0, cx = 0, cy = 0;
    double k1 = 0, k2 = 0, k3 = 0, p1 = 0, p2 = 0;
};

// One resolution's calibration from a factory file.
struct ZedCalibration {
    ZedEye left, right;
    double baseline_mm = 0;
    double ty_mm = 0, tz_mm = 0;
    double rx = 0, cv = 0, rz = 0;  // the right eye's rotation (Rodrigues), rad
};

// Reads `file`'s [LEFT_CAM_<res>], [RIGHT_CAM_<res>] and [STEREO] sections
// (res: "HD" for 1280x720, "FHD", "2K", "VGA"). Throws CameraError::Open
// naming the file, the section and the key that is missing or bad.
ZedCalibration load_zed_calibration(const std::filesystem::path& file, const std::string& resolution = "HD");
// The factory's resolution name of an eye's width and height.
std::string zed_resolution_name(int width, int height);

// Rectification and depth of one side-by-side image. Pure: no device.
class StereoDepth {
public:
    StereoDepth(const ZedCalibration& calibration, cv::Size eye_size, const StereoOptions& options);
    struct Result {
        cv::Mat left_bgr;   // rectified
        cv::Mat1f depth_mm; // NaN where there is no depth
    };
    Result compute(const cv::Mat& side_by_side_bgr) const;
    // The rectified left camera, px.
    double fx() const { return m_fx; }
    double fy() const { return m_fy; }
    double cx() const { return m_cx; }
    double cy() const { return m_cy; }
    double baseline_mm() const { return m_baseline_mm; }

private:
    cv::Size m_eye;
    cv::Mat m_map_l1, m_map_l2, m_map_r1, m_map_r2;
    double m_fx = 0, m_fy = 0, m_cx = 0, m_cy = 0, m_baseline_mm = 0;
    int m_min_disparity = 0, m_num_disparities = 16;
    int m_specular_fill_px = 0;
    double m_min_texture_dn = 0;
};

// A depth image in `unit_mm` (CV_16UC1, 0 = none) of StereoDepth's depth in
// mm: NaN, non-positive or out-of-range values become 0.
cv::Mat depth_image(const cv::Mat1f& depth_mm, double unit_mm);

class ZedCamera final : public Camera {
public:
    explicit ZedCamera(CameraOptions options);
    ~ZedCamera() override;
    void open() override;
    FramePtr grab(double rail_mm, std::chrono::milliseconds timeout) override;
    std::string describe() const override;

private:
    cv::Mat read_raw(std::chrono::milliseconds timeout);
    void start_streaming();
    void stop_streaming();
    void close_device();
    void recover();

    CameraOptions m_opt;
    std::string m_device;      // resolved path
    std::string m_serial;
    bool m_live = false;       // a V4L2 device (streamed by a thread), not a file
    cv::VideoCapture m_cap;
    std::unique_ptr<StereoDepth> m_stereo;
    uint64_t m_frames = 0;
    int m_failures = 0;
    // Streaming: the newest raw frame and how many have come.
    std::thread m_reader;
    std::atomic<bool> m_stop{false};
    std::mutex m_mutex;
    std::condition_variable m_cv;
    cv::Mat m_latest;
    uint64_t m_latest_seq = 0;
};

} // namespace capwatch::drivers
