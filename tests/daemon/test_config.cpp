#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/storage/errors.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <fstream>

using namespace capwatch::app;
using Catch::Matchers::Contains;

TEST_CASE("The embedded simulator config is valid", "[config]") {
    const Config c = default_config();
    CHECK(c.camera.backend == "sim");
    CHECK(c.rail.stops == 17);
    CHECK(c.rail.spacing_mm == Approx(60.0));
    CHECK(c.rail.stop_mm(16) == Approx(960.0));
    CHECK(c.camera.height_mm == Approx(749.0));
    CHECK(c.stitch.method == "orthographic");
    CHECK(c.segment.method == "watershed");
    CHECK(c.segment.min_marker_separation_mm == Approx(19.5));
    CHECK(c.schedule.interval_min == Approx(10.0));
}

TEST_CASE("The segment section picks the method and its physical parameters", "[config]") {
    const Config c = parse_config("segment:\n  method: rd-guidenet\n  min_dynamic_mm: 2.5\n", "s.yaml");
    CHECK(c.segment.method == "rd-guidenet");
    CHECK(c.segment.min_dynamic_mm == Approx(2.5));
    CHECK_THROWS_WITH(parse_config("segment:\n  method: yolo\n", "t.yaml"),
                      Contains("segment.method") && Contains("one of watershed, rd-guidenet"));
    CHECK_THROWS_WITH(parse_config("segment:\n  min_cap_edge_px: 3\n", "u.yaml"),
                      Contains("u.yaml:2:3") && Contains("segment.min_cap_edge_px: unknown key"));
    CHECK_THROWS_WITH(parse_config("segment:\n  cap_colour_share: 1.5\n", "v.yaml"),
                      Contains("segment.cap_colour_share") && Contains("[0, 1]"));
}

TEST_CASE("The far-side share is the depth engine's: a map by engine, or one number for all", "[config]") {
    const Config c = default_config();
    CHECK(depth_engine(c) == "synthetic");
    CHECK(c.segment.far_side_loss_share_synthetic == Approx(0.106));
    CHECK(c.segment.far_side_loss_share_stereo == 0.0);
    Config stereo = c;
    stereo.simulator.depth = "stereo";
    CHECK(depth_engine(stereo) == "stereo");
    Config zed = c;
    zed.camera.backend = "zed";
    CHECK(depth_engine(zed) == "stereo"); // whatever the simulator section says
    const Config both = parse_config("segment:\n  far_side_loss_share:\n    stereo: 0.02\n    synthetic: 0.2\n", "m.yaml");
    CHECK(both.segment.far_side_loss_share_stereo == Approx(0.02));
    CHECK(both.segment.far_side_loss_share_synthetic == Approx(0.2));
    const Config one = parse_config("segment:\n  far_side_loss_share: 0.09\n", "n.yaml");
    CHECK(one.segment.far_side_loss_share_stereo == Approx(0.09));
    CHECK(one.segment.far_side_loss_share_synthetic == Approx(0.09));
    CHECK_THROWS_WITH(parse_config("segment:\n  far_side_loss_share:\n    sgbm: 0.0\n", "o.yaml"),
                      Contains("o.yaml:3:5") && Contains("segment.far_side_loss_share.sgbm: unknown key"));
    CHECK_THROWS_WITH(parse_config("segment:\n  far_side_loss_share:\n    stereo: 2\n", "p.yaml"),
                      Contains("segment.far_side_loss_share.stereo") && Contains("[0, 1]"));
}

TEST_CASE("The shading correction's settings reach the pipeline, and bad ones are named", "[config]") {
    const Config c = parse_config("segment:\n  shading_max_shift_mm: 0.8\n  shading_min_cap_area_mm2: 200\n"
                                  "  shading_min_caps: 20\n",
                                  "s.yaml");
    const capwatch::pipeline::SegmentConfig p = to_pipeline(c.segment, depth_engine(c));
    CHECK(p.shading_max_shift_mm == Approx(0.8));
    CHECK(p.shading_min_cap_area_mm2 == Approx(200.0));
    CHECK(p.shading_min_caps == 20);
    CHECK(to_pipeline(default_config().segment, "synthetic").shading_max_shift_mm == Approx(1.5));
    CHECK_THROWS_WITH(parse_config("segment:\n  shading_min_caps: 0\n", "w.yaml"),
                      Contains("segment.shading_min_caps"));
    CHECK_THROWS_WITH(parse_config("segment:\n  shading_max_shift_mm: -1\n", "x.yaml"),
                      Contains("segment.shading_max_shift_mm") && Contains("[0, 10]"));
}

TEST_CASE("The Jetson deployment config is valid", "[config]") {
    const Config c = load_config(std::string(CAPWATCH_SOURCE_DIR) + "/config/capwatch.yaml");
    CHECK(c.camera.backend == "zed");
    CHECK(c.rail.backend == "grbl");
    CHECK(c.rail.port == "/dev/capwatch-rail");
    CHECK(c.rail.axis == "Y");
    CHECK(c.rail.homing);
    CHECK(c.camera.exposure == 300);
    CHECK(c.camera.specular_fill_radius_mm == Approx(15.0));
    CHECK(c.camera.min_texture_dn == Approx(1.5));
    CHECK(depth_engine(c) == "stereo");
    CHECK(c.segment.far_side_loss_share_stereo == 0.0); // measured on the zed backend's matcher
    CHECK(c.stitch.bin_width_mm == 0.0); // a farm's bins are measured at install
    CHECK(c.stitch.bin_width_sigma_mm == Approx(0.5)); // ... with a tape
    CHECK(default_config().stitch.bin_width_mm == Approx(571.5)); // the simulator's bins
    CHECK(c.light.backend == "gpio");
    CHECK(c.storage.state_dir == "/var/lib/capwatch");
    CHECK(c.rail.home_each_scan);
}

TEST_CASE("Config errors name the file, line, key path and expectation", "[config][bad-input]") {
    CHECK_THROWS_WITH(parse_config("stitch:\n  strip_pxx: 100\n", "a.yaml"),
                      Contains("a.yaml:2:3") && Contains("stitch.strip_pxx: unknown key"));
    CHECK_THROWS_WITH(parse_config("rail:\n  spacing_mm: sixty\n", "b.yaml"),
                      Contains("b.yaml:2:15") && Contains("rail.spacing_mm") && Contains("expected a number"));
    CHECK_THROWS_WITH(parse_config("rail:\n  stops: 0\n", "c.yaml"), Contains("rail.stops") && Contains("[1, 255]"));
    CHECK_THROWS_WITH(parse_config("rail:\n  backend: grbl\n", "d.yaml"), Contains("rail.port") && Contains("required"));
    CHECK_THROWS_WITH(parse_config("rail:\n  stops: 20\n", "e.yaml"), Contains("beyond travel_mm"));
    CHECK_THROWS_WITH(parse_config("camera:\n  backend: kinect\n", "f.yaml"),
                      Contains("camera.backend") && Contains("one of sim, zed, replay"));
    CHECK_THROWS_WITH(parse_config("bed: 5\n", "g.yaml"), Contains("bed: expected a mapping"));
    CHECK_THROWS_WITH(parse_config("light:\n  backend: gpio\n  chip: gpiochip0\n", "h.yaml"), Contains("light.line"));
    CHECK_THROWS_WITH(parse_config("rail:\n  home_each_scan: maybe\n", "i.yaml"), Contains("true or false"));
    CHECK_THROWS_WITH(parse_config("rail:\n  axis: A\n", "j.yaml"), Contains("rail.axis") && Contains("one of X, Y, Z"));
    CHECK_THROWS_WITH(parse_config("switches:\n  - name: door\n    chip: gpiochip0\n", "m.yaml"),
                      Contains("switches[0].line") && Contains("missing"));
    CHECK_THROWS_WITH(parse_config("api:\n  bind: 0.0.0.0\n", "o.yaml"), Contains("api.token") && Contains("beyond this machine"));
    CHECK(parse_config("api:\n  bind: 0.0.0.0\n  token: abc\n", "p.yaml").api.token == "abc");
    CHECK_THROWS_WITH(parse_config("api:\n  port: 70000\n", "q.yaml"), Contains("api.port"));
    const Config sw = parse_config("switches:\n  - name: door\n    chip: gpiochip0\n    line: '12'\n    active_low: true\n", "n.yaml");
    REQUIRE(sw.switches.size() == 1);
    CHECK(sw.switches[0].name == "door");
    CHECK(sw.switches[0].active_low);
    CHECK_THROWS_WITH(parse_config("rail:\n  homing: false\n  home_each_scan: true\n", "k.yaml"),
                      Contains("rail.home_each_scan") && Contains("needs homing"));
    CHECK_THROWS_WITH(parse_config("camera:\n  specular_fill_radius_mm: -2\n", "s.yaml"),
                      Contains("camera.specular_fill_radius_mm") && Contains("[0, 200]"));
    CHECK_THROWS_WITH(parse_config("camera:\n  min_texture_dn: 80\n", "t.yaml"),
                      Contains("camera.min_texture_dn") && Contains("[0, 50]"));
    CHECK_THROWS_WITH(parse_config("stitch:\n  bin_width_mm: -571.5\n", "w.yaml"),
                      Contains("stitch.bin_width_mm") && Contains("[0, 5000]"));
    CHECK_THROWS_WITH(parse_config("stitch:\n  bin_width_sigma_mm: 0\n", "x.yaml"),
                      Contains("stitch.bin_width_sigma_mm"));
    CHECK_THROWS_WITH(parse_config("camera:\n  max_depth_mm: 700\n", "l.yaml"),
                      Contains("camera.max_depth_mm") && Contains("must lie inside"));
    CHECK_THROWS_WITH(parse_config("colour: blue\n", "j.yaml"), Contains("colour: unknown key"));
}

TEST_CASE("A config file that cannot be read is named", "[config][bad-input]") {
    capwatch::testing::TempDir dir("config");
    CHECK_THROWS_WITH(load_config(dir / "absent.yaml"), Contains("absent.yaml") && Contains("cannot be read"));
    std::ofstream(dir / "broken.yaml") << "rail: [\n";
    CHECK_THROWS_AS(load_config(dir / "broken.yaml"), capwatch::storage::FormatError);
    CHECK_THROWS_WITH(load_config(dir.path()), Contains("is a folder"));
}
