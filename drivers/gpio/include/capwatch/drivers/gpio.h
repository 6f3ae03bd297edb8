#pragma once
// The grow-room light panel on a GPIO output line, and optional switch
// inputs (a door or an e-stop that aborts a scan), through libgpiod v1.
//
// The line logic runs against GpioProvider, a seam with two sides: the
// libgpiod one (the real chip) and a fake for tests, so what a light does
// on every path is tested without a chip, and the libgpiod side is tested
// where a machine has none: a missing chip or line fails naming both.

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace capwatch::drivers {

class GpioError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

// One requested line; released (and, for outputs, left inactive) when destroyed.
class GpioLine {
public:
    virtual ~GpioLine() = default;
    virtual void set(bool active) = 0;  // outputs; active-low is applied below
    virtual bool get() = 0;             // inputs (and outputs: the value set)
    virtual std::string describe() const = 0;
};

struct GpioLineSpec {
    std::string chip;          // "gpiochip0", "/dev/gpiochip0", a label or a number
    std::string line;          // an offset ("12") or a line name ("PQ.05")
    bool active_low = false;
    std::string consumer = "capwatch";
};

class GpioProvider {
public:
    virtual ~GpioProvider() = default;
    // Throws GpioError naming the chip and the line.
    virtual std::unique_ptr<GpioLine> request_output(const GpioLineSpec& spec) = 0;
    virtual std::unique_ptr<GpioLine> request_input(const GpioLineSpec& spec) = 0;
};

// The real chips, through libgpiod's v1 C API.
std::unique_ptr<GpioProvider> libgpiod_provider();

class Light {
public:
    virtual ~Light() = default;
    virtual void set(bool on) = 0;
    virtual bool is_on() const = 0;
    virtual std::string describe() const = 0;
};

struct LightOptions {
    GpioLineSpec line;
    double warmup_s = 1.0;     // after switching on, before the first frame
};

// `none` (rigs without a switchable light) and `gpio`. An unknown name
// throws std::invalid_argument listing the known ones. A `gpio` light is
// requested now (so a missing chip fails at start-up) and switched off.
std::unique_ptr<Light> make_light(const std::string& backend, const LightOptions& options,
                                  GpioProvider* provider = nullptr);
std::vector<std::string> light_backends();

// On for a scope: switches the light on and waits its warm-up; off when the
// scope ends by any path, an exception included.
class LightsOn {
public:
    LightsOn(Light& light, double warmup_s);
    ~LightsOn();
    LightsOn(const LightsOn&) = delete;
    LightsOn& operator=(const LightsOn&) = delete;

private:
    Light& m_light;
};

// A switch input (door, e-stop): asserted() is true while it says stop.
class SwitchInput {
public:
    SwitchInput(GpioProvider& provider, const GpioLineSpec& spec);
    bool asserted();
    std::string describe() const;

private:
    std::unique_ptr<GpioLine> m_line;
};

} // namespace capwatch::drivers
