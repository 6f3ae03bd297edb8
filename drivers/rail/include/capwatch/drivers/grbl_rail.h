#pragma once
// The rail driver for stock GRBL 1.1 (one axis of it), over any ByteStream.
//
// Send-response: one line at a time, the next only after its ok, so GRBL's
// 128-byte receive buffer never overflows (our lines are < 40 bytes).
// A move is "G90 G21 G1 <axis><mm> F<mm/min>" then "G4 P0": the dwell's ok
// comes only once the motion has ended, and a status report must then show
// Idle at the target (a '?' right after a move's ok can still report the
// old Idle position). Alarms and timeouts are recovered once: feed hold,
// soft reset, re-home, retry; a second failure fails with the reason and
// leaves the rail stopped.

#include "capwatch/drivers/grbl_protocol.h"
#include "capwatch/drivers/rail.h"
#include "capwatch/drivers/serial_port.h"

#include <chrono>
#include <functional>
#include <map>
#include <memory>
#include <optional>

namespace capwatch::drivers {

class GrblRail final : public Rail {
public:
    // (Re)opens the line to the controller: the serial port in the field,
    // a pseudo-terminal in tests. Throws SerialError.
    using StreamOpener = std::function<std::unique_ptr<ByteStream>()>;

    GrblRail(StreamOpener open, RailOptions options, RailLog log = {});

    void init(bool ready = true) override;
    void home() override;
    void move_to(double rail_mm) override;
    RailStatus status() override;
    void stop() noexcept override;
    std::string describe() const override;
    std::vector<std::string> warnings() const override { return m_warnings; }

    // What $$ reported at init.
    const std::map<int, double>& settings() const { return m_settings; }
    const std::string& version() const { return m_version; }

    // Rail mm <-> GRBL work coordinate of the axis (see home()).
    double work_of(double rail_mm) const;
    double rail_of(double work) const;

private:
    using Clock = std::chrono::steady_clock;

    void connect();
    void wait_banner();
    void read_settings();
    void check_settings();
    void read_offsets();
    void unlock_or_fail(const std::string& why);
    void move_once(double rail_mm);
    void recover(const std::string& why);

    void send_line(const std::string& line);
    void send_realtime(char c);
    // The next parsed line, or nullopt at the deadline. Status reports
    // update the last status, [MSG:..] lines go to the log.
    std::optional<grbl::Reply> next_reply(Clock::time_point deadline);
    // Waits for the ok of `line`; error:N and ALARM:N throw. With
    // `poll_status`, asks '?' every status_poll_s meanwhile.
    void await_ok(const std::string& line, Clock::time_point deadline, bool poll_status);
    grbl::StatusReport query_status(Clock::time_point deadline);
    std::optional<double> position_of(const grbl::StatusReport& s) const;
    [[noreturn]] void fail(RailError::Kind kind, const std::string& what) const;
    [[noreturn]] void fail_serial(const SerialError& e) const; // hang-up: Disconnected, else Timeout
    void note(const std::string& line) const;
    Clock::time_point after(double seconds) const;

    StreamOpener m_open;
    RailOptions m_opt;
    RailLog m_log;
    std::unique_ptr<ByteStream> m_stream;
    grbl::LineSplitter m_splitter;
    std::map<int, double> m_settings;
    std::vector<std::string> m_warnings;
    std::string m_version;
    grbl::Vec3 m_wco;                      // work coordinate offset: WPos = MPos - WCO
    std::optional<grbl::StatusReport> m_last;
    bool m_homed = false;
    bool m_locked = false;                 // GRBL said '$H'|'$X' to unlock
    std::string m_heard;                   // the last unexpected line, for error messages
};

} // namespace capwatch::drivers
