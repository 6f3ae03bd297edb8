#include "capwatch/drivers/zed_camera.h"

#include "capwatch/drivers/disparity_repair.h"
#include "capwatch/drivers/usb.h"

#include <opencv2/imgproc.hpp>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

namespace capwatch::drivers {
namespace fs = std::filesystem;

namespace {

[[noreturn]] void open_error(const std::string& what) { throw CameraError(CameraError::Kind::Open, what); }

// The factory file is INI: [SECTION] lines and key=value lines. Hand-written:
// a dozen lines, and its errors can name the file and line.
using IniSections = std::map<std::string, std::map<std::string, std::string>>;

IniSections read_ini(const fs::path& file) {
    std::ifstream in(file);
    if (!in)
        open_error("ZED calibration " + file.string() +
                   ": cannot read (download SN<serial>.conf once from calib.stereolabs.com and set "
                   "camera.calibration_file)");
    IniSections out;
    std::string line, section;
    int number = 0;
    auto trim = [](std::string s) {
        const auto b = s.find_first_not_of(" \t\r");
        const auto e = s.find_last_not_of(" \t\r");
        return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
    };
    while (std::getline(in, line)) {
        ++number;
        line = trim(line);
        if (line.empty() || line[0] == '#' || line[0] == ';')
            continue;
        if (line.front() == '[') {
            if (line.back() != ']')
                open_error("ZED calibration " + file.string() + ":" + std::to_string(number) + ": bad section line");
            section = line.substr(1, line.size() - 2);
            out[section];
            continue;
        }
        const size_t eq = line.find('=');
        if (eq == std::string::npos || section.empty())
            open_error("ZED calibration " + file.string() + ":" + std::to_string(number) +
                       ": expected key=value inside a [section]");
        out[section][trim(line.substr(0, eq))] = trim(line.substr(eq + 1));
    }
    return out;
}

double ini_number(const IniSections& ini, const fs::path& file, const std::string& section, const std::string& key,
                  std::optional<double> fallback = std::nullopt) {
    const auto s = ini.find(section);
    if (s == ini.end())
        open_error("ZED calibration " + file.string() + ": section [" + section + "] missing");
    const auto k = s->second.find(key);
    if (k == s->second.end()) {
        if (fallback)
            return *fallback;
        open_error("ZED calibration " + file.string() + ": [" + section + "] " + key + " missing");
    }
    char* end = nullptr;
    const double v = std::strtod(k->second.c_str(), &end);
    if (k->second.empty() || *end != '\0' || !std::isfinite(v))
        open_error("ZED calibration " + file.string() + ": [" + section + "] " + key + " = '" + k->second +
                   "' is not a number");
    return v;
}

ZedEye eye_of(const IniSections& ini, const fs::path& file, const std::string& section) {
    ZedEye e;
    e.fx = ini_number(ini, file, section, "fx");
    e.fy = ini_number(ini, file, section, "fy");
    e.cx = ini_number(ini, file, section, "cx");
    e.cy = ini_number(ini, file, section, "cy");
    e.k1 = ini_number(ini, file, section, "k1", 0.0);
    e.k2 = ini_number(ini, file, section, "k2", 0.0);
    e.k3 = ini_number(ini, file, section, "k3", 0.0);
    e.p1 = ini_number(ini, file, section, "p1", 0.0);
    e.p2 = ini_number(ini, file, section, "p2", 0.0);
    if (e.fx <= 0 || e.fy <= 0)
        open_error("ZED calibration " + file.string() + ": [" + section + "] focal lengths must be positive");
    return e;
}

cv::Mat camera_matrix(const ZedEye& e) { return (cv::Mat_<double>(3, 3) << e.fx, 0, e.cx, 0, e.fy, e.cy, 0, 0, 1); }
cv::Mat distortion(const ZedEye& e) { return (cv::Mat_<double>(1, 5) << e.k1, e.k2, e.p1, e.p2, e.k3); }

} // namespace

std::string zed_resolution_name(int width, int height) {
    if (width == 2208 && height == 1242)
        return "2K";
    if (width == 1920 && height == 1080)
        return "FHD";
    if (width == 672 && height == 376)
        return "VGA";
    return "HD";
}

ZedCalibration load_zed_calibration(const fs::path& file, const std::string& resolution) {
    const IniSections ini = read_ini(file);
    ZedCalibration c;
    c.left = eye_of(ini, file, "LEFT_CAM_" + resolution);
    c.right = eye_of(ini, file, "RIGHT_CAM_" + resolution);
    c.baseline_mm = ini_number(ini, file, "STEREO", "Baseline");
    c.ty_mm = ini_number(ini, file, "STEREO", "TY", 0.0);
    c.tz_mm = ini_number(ini, file, "STEREO", "TZ", 0.0);
    c.cv = ini_number(ini, file, "STEREO", "CV_" + resolution, 0.0);
    c.rx = ini_number(ini, file, "STEREO", "RX_" + resolution, 0.0);
    c.rz = ini_number(ini, file, "STEREO", "RZ_" + resolution, 0.0);
    if (c.baseline_mm <= 0)
        open_error("ZED calibration " + file.string() + ": [STEREO] Baseline must be positive");
    return c;
}

StereoDepth::StereoDepth(const ZedCalibration& c, cv::Size eye, const StereoOptions& options)
    : m_eye(eye) {
    const double min_depth_mm = options.min_depth_mm, max_depth_mm = options.max_depth_mm;
    const cv::Mat kl = camera_matrix(c.left), kr = camera_matrix(c.right);
    cv::Mat rotation;
    cv::Rodrigues(cv::Vec3d(c.rx, c.cv, c.rz), rotation);
    const cv::Mat translation = (cv::Mat_<double>(3, 1) << -c.baseline_mm, c.ty_mm, c.tz_mm);
    cv::Mat r1, r2, p1, p2, q;
    cv::stereoRectify(kl, distortion(c.left), kr, distortion(c.right), eye, rotation, translation, r1, r2, p1, p2, q,
                      cv::CALIB_ZERO_DISPARITY, 0.0, eye);
    cv::initUndistortRectifyMap(kl, distortion(c.left), r1, p1, eye, CV_16SC2, m_map_l1, m_map_l2);
    cv::initUndistortRectifyMap(kr, distortion(c.right), r2, p2, eye, CV_16SC2, m_map_r1, m_map_r2);
    m_fx = p1.at<double>(0, 0);
    m_fy = p1.at<double>(1, 1);
    m_cx = p1.at<double>(0, 2);
    m_cy = p1.at<double>(1, 2);
    // P2's translation term is -fx * baseline.
    m_baseline_mm = -p2.at<double>(0, 3) / p2.at<double>(0, 0);
    const double fb = m_fx * m_baseline_mm;
    m_min_disparity = std::max(0, static_cast<int>(std::floor(fb / max_depth_mm)));
    const int max_disparity = static_cast<int>(std::ceil(fb / min_depth_mm));
    m_num_disparities = std::max(16, (max_disparity - m_min_disparity + 15) / 16 * 16);
    m_specular_fill_px = static_cast<int>(std::lround(options.specular_fill_radius_mm * m_fx / options.casing_distance_mm));
    m_min_texture_dn = options.min_texture_dn;
}

// SGBM fills a stretch without texture along the rows from its neighbours
// through the smoothness term: a bin's cross rim, 40 mm up, reads at the
// casing's depth or the floor's, and in broken pieces at its own, which
// look like caps. Measured on tuning seed 103 (frames 4, 8 and 12): the RMS
// horizontal step over 5x5 is 0.4-0.7 levels on a rim's top and 0.8 on
// the floor (sensor noise), and is under 1.5 on 2 % of the casing and 4 %
// of cap tops.
namespace {

void drop_untextured(cv::Mat1f& disparity, const cv::Mat1b& guide, double min_texture_dn) {
    cv::Mat1f step;
    cv::Sobel(guide, step, CV_32F, 1, 0, 3, 1.0 / 8.0); // levels per pixel
    cv::Mat1f energy = step.mul(step);
    cv::blur(energy, energy, cv::Size(5, 5));
    const auto floor = static_cast<float>(min_texture_dn * min_texture_dn);
    for (int y = 0; y < disparity.rows; ++y) {
        const float* e = energy.ptr<float>(y);
        float* d = disparity.ptr<float>(y);
        for (int x = 0; x < disparity.cols; ++x)
            if (e[x] < floor)
                d[x] = std::numeric_limits<float>::quiet_NaN();
    }
}

} // namespace

cv::Mat depth_image(const cv::Mat1f& depth_mm, double unit_mm) {
    cv::Mat depth(depth_mm.size(), CV_16UC1, cv::Scalar(0));
    for (int y = 0; y < depth_mm.rows; ++y)
        for (int x = 0; x < depth_mm.cols; ++x) {
            const float z = depth_mm(y, x);
            if (std::isfinite(z) && z > 0 && z / unit_mm < 65535.0)
                depth.at<uint16_t>(y, x) = static_cast<uint16_t>(std::lround(z / unit_mm));
        }
    return depth;
}

StereoDepth::Result StereoDepth::compute(const cv::Mat& sbs) const {
    const cv::Mat left_raw = sbs(cv::Rect(0, 0, m_eye.width, m_eye.height));
    const cv::Mat right_raw = sbs(cv::Rect(m_eye.width, 0, m_eye.width, m_eye.height));
    Result out;
    cv::Mat right;
    cv::remap(left_raw, out.left_bgr, m_map_l1, m_map_l2, cv::INTER_LINEAR);
    cv::remap(right_raw, right, m_map_r1, m_map_r2, cv::INTER_LINEAR);
    cv::Mat gl, gr;
    cv::cvtColor(out.left_bgr, gl, cv::COLOR_BGR2GRAY);
    cv::cvtColor(right, gr, cv::COLOR_BGR2GRAY);
    // SGBM leaves the first minDisparity + numDisparities columns without a
    // match; pad both images on the left so every column is searched, and
    // keep only matches that land inside the real right image.
    const int pad = m_min_disparity + m_num_disparities;
    cv::copyMakeBorder(gl, gl, 0, 0, pad, 0, cv::BORDER_CONSTANT, cv::Scalar(0));
    cv::copyMakeBorder(gr, gr, 0, 0, pad, 0, cv::BORDER_CONSTANT, cv::Scalar(0));
    // A 3x3 block and weak smoothness terms (P1, P2 = 1 and 8 x block area,
    // an eighth and a quarter of the 8 and 32 OpenCV suggests): caps are
    // smooth, weakly textured domes beside strongly textured casing, and a
    // bigger block or the usual terms let the casing's disparity bleed into
    // the caps. A low uniqueness ratio keeps the weak caps' matches; the
    // guided median below takes out the speckle the weak terms let through.
    // No plain median on SGBM's output: it mixes the no-match marker
    // (minDisparity - 1) into its neighbours, and pulled the tops of caps,
    // where highlights leave such holes, 2.6 mm deep (tuning seed 103,
    // frames 4, 8, 12: the top 15 % of each cap; 0.4 mm without it).
    const int block = 3;
    const cv::Ptr<cv::StereoSGBM> sgbm =
        cv::StereoSGBM::create(m_min_disparity, m_num_disparities, block, block * block, 8 * block * block, 1, 63, 5,
                               100, 1, cv::StereoSGBM::MODE_SGBM_3WAY);
    cv::Mat disparity16;
    sgbm->compute(gl, gr, disparity16);
    const cv::Mat d16 = disparity16(cv::Rect(pad, 0, m_eye.width, m_eye.height));
    cv::Mat1f disparity(m_eye, std::numeric_limits<float>::quiet_NaN());
    for (int y = 0; y < m_eye.height; ++y) {
        const int16_t* d = d16.ptr<int16_t>(y);
        float* out_row = disparity.ptr<float>(y);
        for (int x = 0; x < m_eye.width; ++x) {
            const double disp = d[x] / 16.0;
            if (d[x] <= m_min_disparity * 16 || x - disp < 0) // no match, or one in the padding
                continue;
            out_row[x] = static_cast<float>(disp);
        }
    }
    const cv::Mat1b guide = gl(cv::Rect(pad, 0, m_eye.width, m_eye.height));
    if (m_min_texture_dn > 0)
        drop_untextured(disparity, guide, m_min_texture_dn);
    if (m_specular_fill_px > 0) {
        SpecularPitOptions pits;
        pits.radius_px = m_specular_fill_px;
        fill_specular_pits(disparity, guide, pits);
    }
    // Then the matching noise, without mixing cap and casing across a rim:
    // likeness-weighted neighbours every 2 px within 6 px (6 mm), the
    // casing's dark soil and a cap's white being far apart next to 5 grey
    // levels.
    disparity = guided_weighted_median(disparity, guide, 6, 2, 5.0);
    out.depth_mm = cv::Mat1f(m_eye, std::numeric_limits<float>::quiet_NaN());
    const double fb = m_fx * m_baseline_mm;
    for (int y = 0; y < m_eye.height; ++y) {
        const float* d = disparity.ptr<float>(y);
        float* z = out.depth_mm.ptr<float>(y);
        for (int x = 0; x < m_eye.width; ++x)
            if (d[x] > 0)
                z[x] = static_cast<float>(fb / d[x]);
    }
    return out;
}

ZedCamera::ZedCamera(CameraOptions options) : m_opt(std::move(options)) {}

ZedCamera::~ZedCamera() { close_device(); }

std::string ZedCamera::describe() const {
    return "ZED (" + (m_serial.empty() ? std::string("serial unknown") : "SN" + m_serial) + ") on " +
           (m_device.empty() ? m_opt.device : m_device);
}

void ZedCamera::open() {
    m_device = m_opt.device;
    m_serial = m_opt.serial;
    std::optional<UsbDeviceInfo> usb;
    if (m_device == "auto") {
        const UsbScan scan = scan_usb();
        usb = find_zed(scan, m_opt.serial);
        if (!usb)
            open_error("camera auto: no ZED (USB vendor 2b03" +
                       (m_opt.serial.empty() ? std::string() : ", serial " + m_opt.serial) + ") with a video node" +
                       (scan.error.empty() ? std::string() : " (" + scan.error + ")"));
        m_device = usb->video.front();
        m_serial = usb->serial;
    }
    if (m_opt.calibration_file.empty())
        open_error("camera zed: no calibration_file (the factory's SN" +
                   (m_serial.empty() ? std::string("<serial>") : m_serial) + ".conf)");
    const ZedCalibration calibration =
        load_zed_calibration(m_opt.calibration_file, zed_resolution_name(m_opt.width, m_opt.height));
    m_stereo = std::make_unique<StereoDepth>(calibration, cv::Size(m_opt.width, m_opt.height), m_opt.stereo);
    m_live = m_device.rfind("/dev/video", 0) == 0;
    if (m_live) {
        if (!m_cap.open(m_device, cv::CAP_V4L2))
            open_error("camera zed: cannot open " + m_device + " (in the video group? another program using it?)");
        m_cap.set(cv::CAP_PROP_FOURCC, cv::VideoWriter::fourcc('Y', 'U', 'Y', 'V'));
        m_cap.set(cv::CAP_PROP_FRAME_WIDTH, 2 * m_opt.width);
        m_cap.set(cv::CAP_PROP_FRAME_HEIGHT, m_opt.height);
        m_cap.set(cv::CAP_PROP_FPS, m_opt.fps);
        m_cap.set(cv::CAP_PROP_BUFFERSIZE, 1);
        if (m_opt.exposure >= 0) {
            m_cap.set(cv::CAP_PROP_AUTO_EXPOSURE, 1); // V4L2: 1 = manual
            m_cap.set(cv::CAP_PROP_EXPOSURE, m_opt.exposure);
        }
        if (m_opt.gain >= 0)
            m_cap.set(cv::CAP_PROP_GAIN, m_opt.gain);
        start_streaming();
    } else if (!m_cap.open(m_device)) {
        open_error("camera zed: cannot open " + m_device + " as a video or an image sequence");
    }
}

void ZedCamera::start_streaming() {
    m_stop = false;
    m_reader = std::thread([this] {
        cv::Mat raw;
        while (!m_stop) {
            if (!m_cap.read(raw) || raw.empty()) {
                std::this_thread::sleep_for(std::chrono::milliseconds(20));
                continue;
            }
            {
                const std::lock_guard lock(m_mutex);
                m_latest = raw.clone(); // the reader's buffer is its own; consumers get a copy
                ++m_latest_seq;
            }
            m_cv.notify_all();
        }
    });
}

void ZedCamera::stop_streaming() {
    m_stop = true;
    if (m_reader.joinable())
        m_reader.join();
}

void ZedCamera::close_device() {
    stop_streaming();
    if (m_cap.isOpened())
        m_cap.release();
}

cv::Mat ZedCamera::read_raw(std::chrono::milliseconds timeout) {
    if (!m_live) {
        cv::Mat raw;
        if (!m_cap.read(raw) || raw.empty())
            throw CameraError(CameraError::Kind::Timeout, "camera zed: no frame from " + m_device +
                                                              " (end of the recorded stream)");
        return raw;
    }
    // Frames already buffered were exposed before the rail stopped: wait for
    // `stale_frames` more than there were when asked.
    std::unique_lock lock(m_mutex);
    const uint64_t want = m_latest_seq + static_cast<uint64_t>(m_opt.stale_frames) + 1;
    if (!m_cv.wait_for(lock, timeout, [&] { return m_latest_seq >= want; }))
        throw CameraError(CameraError::Kind::Timeout, "camera zed: no frame from " + m_device + " within " +
                                                          std::to_string(timeout.count()) + " ms");
    return m_latest.clone();
}

void ZedCamera::recover() {
    close_device();
    if (m_live) {
        // The USB equivalent of replugging it, when we can find it.
        const std::optional<UsbDeviceInfo> usb = find_zed(scan_usb(), m_serial);
        if (usb) {
            try {
                reset_usb_device(usb->busnum, usb->devnum);
                std::this_thread::sleep_for(std::chrono::seconds(2)); // re-enumeration
            } catch (const std::exception&) {
                // Reopening may still work; the next failure says "lost".
            }
        }
    }
    open();
}

FramePtr ZedCamera::grab(double /*rail_mm*/, std::chrono::milliseconds timeout) {
    if (!m_stereo)
        throw CameraError(CameraError::Kind::Open, "camera zed: not open");
    std::string last_error;
    for (int attempt = 0; attempt < std::max(1, m_opt.max_failures); ++attempt) {
        try {
            if (attempt > 0 && m_live)
                recover();
            const cv::Mat raw = read_raw(timeout);
            if (raw.cols != 2 * m_opt.width || raw.rows != m_opt.height)
                throw CameraError(CameraError::Kind::BadFrame,
                                  "camera zed: frame " + std::to_string(raw.cols) + "x" + std::to_string(raw.rows) +
                                      " from " + m_device + ", expected " + std::to_string(2 * m_opt.width) + "x" +
                                      std::to_string(m_opt.height) + " (both eyes side by side)");
            cv::Mat bgr = raw;
            if (raw.channels() == 1)
                cv::cvtColor(raw, bgr, cv::COLOR_GRAY2BGR);
            const StereoDepth::Result r = m_stereo->compute(bgr);
            auto f = std::make_shared<CameraFrame>();
            f->bgr = r.left_bgr;
            f->depth_unit_mm = m_opt.depth_unit_mm;
            f->depth = depth_image(r.depth_mm, m_opt.depth_unit_mm);
            f->fx = m_stereo->fx();
            f->fy = m_stereo->fy();
            f->cx = m_stereo->cx();
            f->cy = m_stereo->cy();
            f->frame_id = ++m_frames;
            f->steady_time = std::chrono::steady_clock::now();
            f->wall_time = std::chrono::system_clock::now();
            f->camera_serial = m_serial;
            check_frame(*f, m_opt.width, m_opt.height, "camera zed (" + m_device + ")");
            m_failures = 0;
            return f;
        } catch (const CameraError& e) {
            last_error = e.what();
            if (!m_live) // a file has no device to reset: its error stands
                throw;
        }
    }
    throw CameraError(CameraError::Kind::Lost, "camera lost after " + std::to_string(m_opt.max_failures) +
                                                   " failed grabs (USB reset and reopen tried): " + last_error);
}

} // namespace capwatch::drivers
