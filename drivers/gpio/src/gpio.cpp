#include "capwatch/drivers/gpio.h"

#include "capwatch/drivers/backends.h"

#include <gpiod.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <thread>

namespace capwatch::drivers {

namespace {

struct ChipCloser {
    void operator()(gpiod_chip* c) const { gpiod_chip_close(c); }
};
using ChipPtr = std::unique_ptr<gpiod_chip, ChipCloser>;

std::string where(const GpioLineSpec& s) { return "GPIO chip '" + s.chip + "' line '" + s.line + "'"; }

bool is_offset(const std::string& s) {
    return !s.empty() && s.find_first_not_of("0123456789") == std::string::npos;
}

class LibgpiodLine final : public GpioLine {
public:
    LibgpiodLine(ChipPtr chip, gpiod_line* line, GpioLineSpec spec, bool output)
        : m_chip(std::move(chip)), m_line(line), m_spec(std::move(spec)), m_output(output) {}
    ~LibgpiodLine() override {
        if (m_output)
            gpiod_line_set_value(m_line, 0); // inactive before the line is let go
        gpiod_line_release(m_line);
    }
    void set(bool active) override {
        if (gpiod_line_set_value(m_line, active ? 1 : 0) != 0)
            throw GpioError(where(m_spec) + ": cannot set: " + std::strerror(errno));
    }
    bool get() override {
        const int v = gpiod_line_get_value(m_line);
        if (v < 0)
            throw GpioError(where(m_spec) + ": cannot read: " + std::strerror(errno));
        return v == 1;
    }
    std::string describe() const override { return where(m_spec) + (m_spec.active_low ? " (active low)" : ""); }

private:
    ChipPtr m_chip;  // the line lives in the chip: released before it closes
    gpiod_line* m_line;
    GpioLineSpec m_spec;
    bool m_output;
};

class LibgpiodProvider final : public GpioProvider {
public:
    std::unique_ptr<GpioLine> request_output(const GpioLineSpec& spec) override { return request(spec, true); }
    std::unique_ptr<GpioLine> request_input(const GpioLineSpec& spec) override { return request(spec, false); }

private:
    static std::unique_ptr<GpioLine> request(const GpioLineSpec& spec, bool output) {
        ChipPtr chip(gpiod_chip_open_lookup(spec.chip.c_str()));
        if (!chip)
            throw GpioError(where(spec) + ": no such GPIO chip (" + std::strerror(errno) +
                            "; `gpiodetect` lists the chips)");
        gpiod_line* line = nullptr;
        if (is_offset(spec.line)) {
            const unsigned offset = static_cast<unsigned>(std::stoul(spec.line));
            if (offset >= gpiod_chip_num_lines(chip.get()))
                throw GpioError(where(spec) + ": the chip has " + std::to_string(gpiod_chip_num_lines(chip.get())) +
                                " lines");
            line = gpiod_chip_get_line(chip.get(), offset);
        } else {
            line = gpiod_chip_find_line(chip.get(), spec.line.c_str());
        }
        if (!line)
            throw GpioError(where(spec) + ": no such line on the chip (`gpioinfo` lists them)");
        const int flags = spec.active_low ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0;
        const int rc = output ? gpiod_line_request_output_flags(line, spec.consumer.c_str(), flags, 0)
                              : gpiod_line_request_input_flags(line, spec.consumer.c_str(), flags);
        if (rc != 0)
            throw GpioError(where(spec) + ": cannot request the line (" + std::strerror(errno) +
                            (errno == EBUSY ? "; another program holds it" : "") + ")");
        return std::make_unique<LibgpiodLine>(std::move(chip), line, spec, output);
    }
};

class NoLight final : public Light {
public:
    void set(bool on) override { m_on = on; }
    bool is_on() const override { return m_on; }
    std::string describe() const override { return "no switchable light"; }

private:
    bool m_on = false;
};

class GpioLight final : public Light {
public:
    explicit GpioLight(std::unique_ptr<GpioLine> line) : m_line(std::move(line)) { m_line->set(false); }
    ~GpioLight() override {
        try {
            m_line->set(false);
        } catch (...) {
            // The line's own release sets it inactive too.
        }
    }
    void set(bool on) override {
        m_line->set(on);
        m_on = on;
    }
    bool is_on() const override { return m_on; }
    std::string describe() const override { return "light panel on " + m_line->describe(); }

private:
    std::unique_ptr<GpioLine> m_line;
    bool m_on = false;
};

} // namespace

std::unique_ptr<GpioProvider> libgpiod_provider() { return std::make_unique<LibgpiodProvider>(); }

std::vector<std::string> light_backends() { return {"none", "gpio"}; }

std::unique_ptr<Light> make_light(const std::string& backend, const LightOptions& options, GpioProvider* provider) {
    if (backend == "none")
        return std::make_unique<NoLight>();
    if (backend == "gpio") {
        if (options.line.chip.empty() || options.line.line.empty())
            throw GpioError("light: backend gpio needs light.chip and light.line");
        std::unique_ptr<GpioProvider> own;
        if (!provider) {
            own = libgpiod_provider();
            provider = own.get();
        }
        return std::make_unique<GpioLight>(provider->request_output(options.line));
    }
    unknown_backend("light", backend, light_backends());
}

LightsOn::LightsOn(Light& light, double warmup_s) : m_light(light) {
    m_light.set(true);
    if (warmup_s > 0)
        std::this_thread::sleep_for(std::chrono::duration<double>(warmup_s));
}

LightsOn::~LightsOn() {
    try {
        m_light.set(false);
    } catch (...) {
        // Nothing more to do on this path; the light's destructor tries again.
    }
}

SwitchInput::SwitchInput(GpioProvider& provider, const GpioLineSpec& spec) : m_line(provider.request_input(spec)) {}
bool SwitchInput::asserted() { return m_line->get(); }
std::string SwitchInput::describe() const { return m_line->describe(); }

} // namespace capwatch::drivers
