// The serial port on a real tty: the slave side of a pseudo-terminal.
#include "capwatch/drivers/serial_port.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <chrono>
#include <fstream>

#include <termios.h>
#include <unistd.h>

using namespace capwatch::drivers;
using Catch::Matchers::Contains;
using namespace std::chrono_literals;

namespace {

struct Pty {
    UniqueFd master;
    std::string slave_path;
    Pty() {
        PtyPair p = open_pty();
        master = std::move(p.master);
        slave_path = p.slave_path;
    }
};

} // namespace

TEST_CASE("serial port: raw bytes both ways, reads time out, hang-up is a disconnect", "[serial]") {
    Pty pty;
    SerialPort port = SerialPort::open(pty.slave_path, 115200);
    CHECK(port.name() == pty.slave_path);

    // Raw: CR, LF, 0x18 and 0x7f pass untouched, nothing is echoed back.
    const std::string bytes("G1 Y10\r\n\x18?\x7f", 10);
    port.write_all(bytes, 500ms);
    char buf[64];
    ssize_t n = ::read(pty.master.get(), buf, sizeof buf);
    REQUIRE(n == static_cast<ssize_t>(bytes.size()));
    CHECK(std::string(buf, static_cast<size_t>(n)) == bytes);
    REQUIRE(::write(pty.master.get(), "ok\r\n", 4) == 4);
    n = static_cast<ssize_t>(port.read_some(buf, sizeof buf, 500ms));
    CHECK(std::string(buf, static_cast<size_t>(n)) == "ok\r\n");

    const auto t0 = std::chrono::steady_clock::now();
    CHECK(port.read_some(buf, sizeof buf, 120ms) == 0);
    CHECK(std::chrono::steady_clock::now() - t0 >= 100ms);

    pty.master.reset(); // the board loses power / the cable is pulled
    try {
        (void)port.read_some(buf, sizeof buf, 500ms);
        FAIL("read after hang-up did not throw");
    } catch (const SerialError& e) {
        CHECK(e.disconnected());
        CHECK_THAT(e.what(), Contains(pty.slave_path));
    }
}

TEST_CASE("serial port: one owner at a time, and clear errors naming the path", "[serial][bad-input]") {
    Pty pty;
    SerialPort first = SerialPort::open(pty.slave_path, 115200);
    CHECK_THROWS_WITH(SerialPort::open(pty.slave_path, 115200), Contains(pty.slave_path) && Contains("in use"));

    CHECK_THROWS_WITH(SerialPort::open("/dev/ttyACM-capwatch-none", 115200),
                      Contains("/dev/ttyACM-capwatch-none") && Contains("cannot open"));
    CHECK_THROWS_WITH(SerialPort::open(pty.slave_path, 12345), Contains("unsupported baud rate 12345"));
    capwatch::testing::TempDir dir("serial");
    const auto file = dir / "not-a-tty";
    std::ofstream(file) << "x";
    CHECK_THROWS_WITH(SerialPort::open(file.string(), 115200), Contains("not a serial line"));
}
