// The light panel's logic through the GPIO seam, and the real libgpiod
// side where this machine has no chip: both name the chip and the line.
#include "capwatch/drivers/gpio.h"

#include <catch2/catch.hpp>

#include <map>

using namespace capwatch::drivers;
using Catch::Matchers::Contains;

namespace {

// A fake chip set: records every value a line was driven to, and whether
// the line is still requested. Active-low is applied as the kernel would,
// so `physical` is the voltage level.
struct FakeChips final : GpioProvider {
    struct LineState {
        bool requested = false;
        bool physical_high = false;
        bool active_low = false;
        std::vector<bool> history; // logical values set
    };
    std::map<std::string, std::map<std::string, LineState>> chips;

    struct Line final : GpioLine {
        LineState& s;
        std::string name;
        Line(LineState& state, std::string n) : s(state), name(std::move(n)) {}
        ~Line() override {
            set(false);
            s.requested = false;
        }
        void set(bool active) override {
            s.history.push_back(active);
            s.physical_high = active != s.active_low;
        }
        bool get() override { return s.physical_high != s.active_low; }
        std::string describe() const override { return name; }
    };

    std::unique_ptr<GpioLine> request(const GpioLineSpec& spec) {
        const auto chip = chips.find(spec.chip);
        if (chip == chips.end())
            throw GpioError("GPIO chip '" + spec.chip + "' line '" + spec.line + "': no such GPIO chip");
        const auto line = chip->second.find(spec.line);
        if (line == chip->second.end())
            throw GpioError("GPIO chip '" + spec.chip + "' line '" + spec.line + "': no such line");
        if (line->second.requested)
            throw GpioError("busy");
        line->second.requested = true;
        line->second.active_low = spec.active_low;
        return std::make_unique<Line>(line->second, spec.chip + "/" + spec.line);
    }
    std::unique_ptr<GpioLine> request_output(const GpioLineSpec& spec) override { return request(spec); }
    std::unique_ptr<GpioLine> request_input(const GpioLineSpec& spec) override { return request(spec); }
};

LightOptions light_on(const std::string& chip, const std::string& line, bool active_low = false) {
    LightOptions o;
    o.line.chip = chip;
    o.line.line = line;
    o.line.active_low = active_low;
    o.warmup_s = 0.01;
    return o;
}

} // namespace

TEST_CASE("gpio light: off at start, on for a scope, off on every way out", "[gpio]") {
    FakeChips fake;
    fake.chips["gpiochip0"]["12"] = {};
    auto& line = fake.chips["gpiochip0"]["12"];
    {
        const auto light = make_light("gpio", light_on("gpiochip0", "12"), &fake);
        CHECK(line.requested);
        CHECK_FALSE(line.physical_high); // requested switched off
        {
            LightsOn on(*light, 0.01);
            CHECK(line.physical_high);
            CHECK(light->is_on());
        }
        CHECK_FALSE(line.physical_high);
        // An exception mid-scan still switches it off.
        try {
            LightsOn on(*light, 0.0);
            CHECK(line.physical_high);
            throw std::runtime_error("camera lost");
        } catch (const std::runtime_error&) {
        }
        CHECK_FALSE(line.physical_high);
        light->set(true); // left on by a caller: the light's end switches it off
    }
    CHECK_FALSE(line.physical_high);
    CHECK_FALSE(line.requested);
    CHECK(line.history.back() == false);
}

TEST_CASE("gpio light: active-low panels are driven low when on", "[gpio]") {
    FakeChips fake;
    fake.chips["gpiochip1"]["PQ.05"] = {};
    auto& line = fake.chips["gpiochip1"]["PQ.05"];
    const auto light = make_light("gpio", light_on("gpiochip1", "PQ.05", true), &fake);
    CHECK(line.physical_high); // off = high for an active-low panel
    light->set(true);
    CHECK_FALSE(line.physical_high);
}

TEST_CASE("gpio: a door switch reads asserted through the seam", "[gpio]") {
    FakeChips fake;
    fake.chips["gpiochip0"]["door"] = {};
    GpioLineSpec spec{"gpiochip0", "door", false, "capwatch"};
    SwitchInput door(fake, spec);
    CHECK_FALSE(door.asserted());
    fake.chips["gpiochip0"]["door"].physical_high = true;
    CHECK(door.asserted());
}

TEST_CASE("gpio: a missing chip or line fails at start-up naming both", "[gpio][bad-input]") {
    FakeChips fake;
    fake.chips["gpiochip0"]["12"] = {};
    CHECK_THROWS_WITH(make_light("gpio", light_on("gpiochip0", "99"), &fake),
                      Contains("gpiochip0") && Contains("'99'") && Contains("no such line"));
    // The real libgpiod side, on a chip no machine has.
    CHECK_THROWS_WITH(make_light("gpio", light_on("gpiochip-capwatch-none", "7")),
                      Contains("gpiochip-capwatch-none") && Contains("line '7'") && Contains("no such GPIO chip"));
    CHECK_THROWS_WITH(make_light("gpio", light_on("", "")), Contains("light.chip"));
    CHECK_THROWS_WITH(make_light("relay", {}), Contains("unknown light backend 'relay'") && Contains("none, gpio"));
    const auto none = make_light("none", {});
    none->set(true);
    CHECK(none->is_on());
}
