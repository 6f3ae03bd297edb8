// The zed backend's whole path without a camera: the simulator renders a
// left/right pair 63 mm apart, written as a side-by-side image sequence
// that OpenCV opens in place of /dev/videoN, through a factory-format
// calibration file. The depth must match the rendered truth.
#include "capwatch/drivers/zed_camera.h"
#include "capwatch/sim/rasterizer.h"
#include "capwatch/sim/renderer.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>

using namespace capwatch::drivers;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;
namespace sim = capwatch::sim;

namespace {

void write_calibration(const fs::path& file, const sim::SimCamera& c, bool with_right = true) {
    std::ofstream out(file);
    for (const char* eye : {"LEFT_CAM_HD", "RIGHT_CAM_HD"}) {
        if (!with_right && std::string(eye) == "RIGHT_CAM_HD")
            continue;
        out << "[" << eye << "]\ncx=" << c.cx << "\ncy=" << c.cy << "\nfx=" << c.fx << "\nfy=" << c.fy
            << "\nk1=0\nk2=0\np1=0\np2=0\nk3=0\n\n";
    }
    out << "[STEREO]\nBaseline=" << c.baseline_mm << "\nTY=0\nTZ=0\nCV_HD=0\nRX_HD=0\nRZ_HD=0\n";
}

struct Pair {
    cv::Mat sbs;
    cv::Mat1f true_z;
    cv::Mat1i surface;
};

Pair render_pair(const sim::BedRenderer& r, const sim::SimScene& scene, cv::Point2d left_at) {
    const sim::RenderedFrame left = r.render(scene, left_at, 11);
    const sim::RenderedFrame right = r.render(scene, {left_at.x + r.camera().baseline_mm, left_at.y}, 12);
    Pair p;
    cv::hconcat(left.rgb, right.rgb, p.sbs);
    p.true_z = left.true_z;
    p.surface = left.surface;
    return p;
}

} // namespace

TEST_CASE("zed: depth from a rendered side-by-side pair within 2 mm of the truth on casing and caps, 95 % covered", "[sim][camera][zed]") {
    sim::BedScenario scenario = sim::scenario_preset("default");
    scenario.seed = 7;
    const sim::BedModel model(scenario);
    const sim::SimCamera cam;
    const sim::BedRenderer renderer(model, cam);
    const sim::SimScene scene = renderer.prepare(model.state_at(40.0), 1);

    TempDir dir("zed");
    const fs::path calib = dir / "SN10027514.conf";
    write_calibration(calib, cam);
    std::vector<Pair> pairs;
    for (int i = 0; i < 2; ++i) {
        pairs.push_back(render_pair(renderer, scene, {0.0, 300.0 + 60.0 * i}));
        char name[32];
        std::snprintf(name, sizeof name, "sbs_%02d.png", i);
        cv::imwrite((dir / name).string(), pairs.back().sbs);
    }

    CameraOptions o;
    o.device = (dir / "sbs_%02d.png").string();
    o.calibration_file = calib.string();
    o.serial = "10027514";
    auto camera = make_camera("zed", o);
    camera->open();
    for (int i = 0; i < 2; ++i) {
        const FramePtr f = camera->grab(60.0 * i, std::chrono::milliseconds(1000));
        REQUIRE(f);
        CHECK(f->frame_id == static_cast<uint64_t>(i + 1));
        CHECK(f->bgr.size() == cv::Size(1280, 720));
        CHECK(f->fx == Approx(cam.fx).epsilon(0.01));
        CHECK(f->camera_serial == "10027514");
        // Where both eyes see the casing: not the left strip a point at the
        // casing's depth leaves the right image from (fx * B / Z columns).
        const int seen_from = static_cast<int>(std::ceil(cam.fx * cam.baseline_mm / cam.height_mm));
        std::vector<double> errors;
        long missing = 0, total = 0;
        const cv::Mat1f& truth = pairs[static_cast<size_t>(i)].true_z;
        const cv::Mat1i& surface = pairs[static_cast<size_t>(i)].surface;
        for (int y = 0; y < truth.rows; ++y)
            for (int x = seen_from; x < truth.cols; ++x) {
                const float t = truth(y, x);
                // Casing and caps, as the issue measures it: not the bin's
                // rim (plain plastic, no texture to match) or the floor.
                if (!sim::is_casing_or_cap(sim::surface_kind(surface(y, x))))
                    continue;
                ++total;
                const uint16_t d = f->depth.at<uint16_t>(y, x);
                if (d == 0) {
                    ++missing;
                    continue;
                }
                errors.push_back(std::abs(d * f->depth_unit_mm - t));
            }
        REQUIRE(total > 250000);
        std::nth_element(errors.begin(), errors.begin() + static_cast<long>(errors.size() / 2), errors.end());
        const double median = errors[errors.size() / 2];
        const double missing_share = static_cast<double>(missing) / static_cast<double>(total);
        INFO("frame " << i << ": median |error| " << median << " mm, " << 100 * missing_share << " % without depth");
        // The figures. Without the highlight repair the caps read
        // 2.6 mm deep and this frame 2.1 mm (see disparity_repair.h).
        CHECK(median <= 2.0);
        CHECK(missing_share <= 0.05);
    }
    // The recorded stream ends: a clear error, no hang.
    CHECK_THROWS_WITH(camera->grab(120.0, std::chrono::milliseconds(200)), Contains("end of the recorded stream"));

    // What the highlight repair buys: cap tops read several mm deep at their
    // highlights without it.
    const auto cap_top_bias_mm = [&](double fill_radius_mm) {
        StereoOptions so;
        so.specular_fill_radius_mm = fill_radius_mm;
        const StereoDepth stereo(load_zed_calibration(calib), cv::Size(1280, 720), so);
        const cv::Mat1f z = stereo.compute(pairs[0].sbs).depth_mm;
        std::vector<double> signed_errors;
        for (int y = 0; y < z.rows; ++y)
            for (int x = 0; x < z.cols; ++x)
                if (sim::surface_kind(pairs[0].surface(y, x)) == sim::SurfaceKind::CapTop && std::isfinite(z(y, x)))
                    signed_errors.push_back(z(y, x) - pairs[0].true_z(y, x));
        REQUIRE(signed_errors.size() > 100000);
        std::nth_element(signed_errors.begin(), signed_errors.begin() + static_cast<long>(signed_errors.size() / 2),
                         signed_errors.end());
        return signed_errors[signed_errors.size() / 2];
    };
    const double with_repair = cap_top_bias_mm(15.0), without = cap_top_bias_mm(0.0);
    INFO("cap tops read " << with_repair << " mm deep with the repair, " << without << " mm without");
    CHECK(without > with_repair + 0.5);
    CHECK(std::abs(with_repair) < 2.0);
}

TEST_CASE("zed: a bin's cross rim, with nothing to match along the rows, gets no depth rather than a wrong one", "[sim][camera][zed]") {
    sim::BedScenario scenario = sim::scenario_preset("default");
    scenario.seed = 7;
    const sim::BedModel model(scenario);
    REQUIRE(model.bins().size() >= 2);
    const sim::SimCamera cam;
    const sim::BedRenderer renderer(model, cam);
    const sim::SimScene scene = renderer.prepare(model.state_at(40.0), 1);
    // Over the gap between the first two bins: both cross rims in view.
    const double gap_y = 0.5 * (model.bins()[0].y1 + model.bins()[1].y0);
    const Pair pair = render_pair(renderer, scene, {0.0, gap_y});
    TempDir dir("zed-rim");
    const fs::path calib = dir / "SN1.conf";
    write_calibration(calib, cam);

    struct Tally {
        long rim = 0, rim_wrong = 0;         // cross rim pixels; with a depth more than 3 mm off
        long casing_or_cap = 0, covered = 0; // and how many of those have depth
    };
    const auto tally = [&](double min_texture_dn) {
        StereoOptions so;
        so.min_texture_dn = min_texture_dn;
        const StereoDepth stereo(load_zed_calibration(calib), cv::Size(cam.width, cam.height), so);
        const cv::Mat1f z = stereo.compute(pair.sbs).depth_mm;
        const int seen_from = static_cast<int>(std::ceil(cam.fx * cam.baseline_mm / cam.height_mm));
        // The cross rims only: the long rims along the bed's sides stand
        // across the rows, which is texture to match.
        const double inside_long_rims_mm = model.bins()[0].inner_x1 - 20.0;
        const auto column_at = [&](double x_mm) {
            return static_cast<int>(cam.cx + cam.fx * x_mm / (cam.height_mm - scenario.rim_height_mm));
        };
        const int cross_from = column_at(-inside_long_rims_mm), cross_to = column_at(inside_long_rims_mm);
        Tally t;
        for (int y = 0; y < z.rows; ++y)
            for (int x = seen_from; x < z.cols; ++x) {
                const sim::SurfaceKind kind = sim::surface_kind(pair.surface(y, x));
                const bool has = std::isfinite(z(y, x));
                if (kind == sim::SurfaceKind::Rim) {
                    if (x < cross_from || x > cross_to)
                        continue;
                    ++t.rim;
                    t.rim_wrong += has && std::abs(z(y, x) - pair.true_z(y, x)) > 3.0f;
                } else if (sim::is_casing_or_cap(kind)) {
                    ++t.casing_or_cap;
                    t.covered += has;
                }
            }
        return t;
    };
    const Tally gated = tally(1.5), ungated = tally(0.0);
    INFO("rim pixels " << gated.rim << ": wrong by > 3 mm " << ungated.rim_wrong << " ungated, " << gated.rim_wrong
                       << " gated; casing and caps covered " << ungated.covered << " -> " << gated.covered << " of "
                       << gated.casing_or_cap);
    REQUIRE(gated.rim > 10000);
    // Without the gate nearly half the rims read wrong (more than half on
    // point-sampled images, whose rim edges are sharper).
    CHECK(ungated.rim_wrong > gated.rim / 3);
    CHECK(gated.rim_wrong * 4 < ungated.rim_wrong);
    // The casing and the caps keep their depth.
    CHECK(gated.covered >= 0.95 * static_cast<double>(gated.casing_or_cap));
    CHECK(ungated.covered - gated.covered <= 0.05 * static_cast<double>(gated.casing_or_cap));
}

TEST_CASE("zed: wrong frame sizes, black frames and broken calibration files are refused", "[camera][zed][bad-input]") {
    TempDir dir("zed");
    const sim::SimCamera cam;
    const fs::path calib = dir / "SN1.conf";
    write_calibration(calib, cam);
    // A 1920x1080 stream where HD720 side by side was expected.
    cv::imwrite((dir / "big_00.png").string(), cv::Mat(1080, 1920, CV_8UC3, cv::Scalar(90, 90, 90)));
    CameraOptions o;
    o.device = (dir / "big_%02d.png").string();
    o.calibration_file = calib.string();
    auto big = make_camera("zed", o);
    big->open();
    CHECK_THROWS_WITH(big->grab(0, std::chrono::milliseconds(200)),
                      Contains("frame 1920x1080") && Contains("expected 2560x720"));
    // A black frame: the panel is off.
    cv::imwrite((dir / "black_00.png").string(), cv::Mat(720, 2560, CV_8UC3, cv::Scalar(0, 0, 0)));
    o.device = (dir / "black_%02d.png").string();
    auto black = make_camera("zed", o);
    black->open();
    CHECK_THROWS_WITH(black->grab(0, std::chrono::milliseconds(200)), Contains("black frame"));

    // Calibration files: a missing section, a missing key, a bad number.
    const fs::path no_right = dir / "SN2.conf";
    write_calibration(no_right, cam, false);
    CHECK_THROWS_WITH(load_zed_calibration(no_right), Contains("SN2.conf") && Contains("[RIGHT_CAM_HD] missing"));
    const fs::path bad = dir / "SN3.conf";
    std::ofstream(bad) << "[LEFT_CAM_HD]\nfx=abc\n";
    CHECK_THROWS_WITH(load_zed_calibration(bad), Contains("[LEFT_CAM_HD] fx = 'abc' is not a number"));
    CHECK_THROWS_WITH(load_zed_calibration(dir / "SN4.conf"), Contains("SN4.conf") && Contains("cannot read"));
    o.device = "/dev/video-capwatch-none";
    o.calibration_file = calib.string();
    CHECK_THROWS_WITH(make_camera("zed", o)->open(), Contains("/dev/video-capwatch-none"));
    CHECK_THROWS_WITH(make_camera("kinect", o), Contains("unknown camera backend 'kinect'") && Contains("zed, replay, sim"));
}
