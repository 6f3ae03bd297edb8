// GRBL 1.1's lines, as the firmware prints them, through the pure parser.
#include "capwatch/drivers/grbl_protocol.h"

#include <catch2/catch.hpp>

using namespace capwatch::drivers::grbl;
using Kind = Reply::Kind;

TEST_CASE("grbl: replies, alarms, banner, messages and settings parse", "[grbl]") {
    CHECK(parse_line("ok").kind == Kind::Ok);
    const Reply e = parse_line("error:20");
    CHECK(e.kind == Kind::Error);
    CHECK(e.code == 20);
    CHECK(std::string(error_text(20)) == "unsupported or invalid G-code command");
    const Reply a = parse_line("ALARM:2");
    CHECK(a.kind == Kind::Alarm);
    CHECK(a.code == 2);
    CHECK_THAT(alarm_text(2), Catch::Contains("soft limit"));
    CHECK(std::string(alarm_text(42)) == "unknown alarm");
    CHECK(describe_error(20) == "error:20 (unsupported or invalid G-code command)");
    CHECK(describe_alarm(3) == "ALARM:3 (reset while moving; position lost, re-home)");
    // The offsets of a $# listing read like positions.
    REQUIRE(parse_vec3("0.000,-1000.000,2.5"));
    CHECK(parse_vec3("0.000,-1000.000,2.5")->y == -1000.0);
    CHECK_FALSE(parse_vec3("0.000,,1"));
    const Reply b = parse_line("Grbl 1.1h ['$' for help]");
    CHECK(b.kind == Kind::Banner);
    CHECK(b.text == "1.1h");
    const Reply m = parse_line("[MSG:'$H'|'$X' to unlock]");
    CHECK(m.kind == Kind::Message);
    CHECK(m.text == "MSG:'$H'|'$X' to unlock");
    CHECK(parse_line("[G54:0.000,-1000.000,0.000]").kind == Kind::Message);
    const Reply s = parse_line("$131=1000.000");
    CHECK(s.kind == Kind::Setting);
    CHECK(s.code == 131);
    CHECK(s.value == 1000.0);
    CHECK(parse_line("$22=1").value == 1.0);
    // Look-alikes are garbage, never a reply.
    for (const char* junk : {"ok?", "error:", "error:x", "ALARM:", "okay", "$=1", "$12=abc", "\x7f\xfe#%", "Ok"})
        CHECK(parse_line(junk).kind == Kind::Garbage);
}

TEST_CASE("grbl: status reports in every state and field mix", "[grbl]") {
    const Reply idle = parse_line("<Idle|MPos:0.000,-60.000,0.000|FS:0,0|WCO:0.000,-1000.000,0.000>");
    REQUIRE(idle.kind == Kind::Status);
    CHECK(idle.status.state == MachineState::Idle);
    REQUIRE(idle.status.mpos);
    CHECK(idle.status.mpos->y == -60.0);
    REQUIRE(idle.status.wco);
    CHECK(idle.status.wco->axis('Y') == -1000.0);
    CHECK(idle.status.feed == 0.0);
    CHECK_FALSE(idle.status.wpos);

    const Reply hold = parse_line("<Hold:0|WPos:1.500,2.000,3.000|Bf:15,128|FS:500,8000|Ov:100,90,80|Pn:XZ>");
    REQUIRE(hold.kind == Kind::Status);
    CHECK(hold.status.state == MachineState::Hold);
    CHECK(hold.status.substate == 0);
    CHECK(hold.status.wpos->x == 1.5);
    CHECK(hold.status.planner_free == 15);
    CHECK(hold.status.rx_free == 128);
    CHECK(hold.status.feed == 500.0);
    CHECK(hold.status.overrides == std::array<int, 3>{100, 90, 80});
    CHECK(hold.status.pins == "XZ");

    CHECK(parse_line("<Run|MPos:10.000,-20.000,0.000|F:3000>").status.feed == 3000.0); // F: without spindle
    CHECK(parse_line("<Door:1|MPos:0,0,0|FS:0,0>").status.substate == 1);
    CHECK(parse_line("<Jog|WPos:0.000,5.000,0.000|FS:100,0>").status.state == MachineState::Jog);
    CHECK(parse_line("<Home|MPos:0.000,0.000,0.000|FS:0,0>").status.state == MachineState::Home);
    CHECK(parse_line("<Alarm|MPos:0.000,0.000,0.000|FS:0,0>").status.state == MachineState::Alarm);
    CHECK(parse_line("<Check|MPos:0.000,0.000,0.000>").status.state == MachineState::Check);
    // A 4-axis build and unknown fields of a later version still parse.
    const Reply four = parse_line("<Idle|MPos:1.000,2.000,3.000,4.000|Ln:99|A:SF|FS:0,0>");
    REQUIRE(four.kind == Kind::Status);
    CHECK(four.status.mpos->z == 3.0);

    for (const char* bad : {"<Idle>", "<Idle|MPos:abc>", "<Bogus|MPos:0,0,0>", "<Idle|MPos:1,,3>", "<Hold:x|MPos:0,0,0>",
                            "<Idle|MPos:0,0,0|Bf:15>", "<Idle|MPos>", "<Idle|MPos:0,0,0"})
        CHECK(parse_line(bad).kind == Kind::Garbage);
}

TEST_CASE("grbl: lines split across reads, any line ending, garbage and overlong lines", "[grbl]") {
    LineSplitter s;
    s.feed("o");
    CHECK_FALSE(s.next());
    s.feed("k\r");
    CHECK(s.next() == std::string("ok"));
    // "\r\n", "\n", "\r" and "\n\r" all end a line; empty lines vanish.
    s.feed("\nerror:9\n\r<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n\r\nALARM:3\r");
    CHECK(s.next() == std::string("error:9"));
    CHECK(s.next() == std::string("<Idle|MPos:0.000,0.000,0.000|FS:0,0>"));
    CHECK(s.next() == std::string("ALARM:3"));
    CHECK_FALSE(s.next());
    // A status report cut in the middle of a number.
    s.feed("<Run|MPos:0.000,-12.");
    CHECK_FALSE(s.next());
    CHECK(s.pending_bytes() == 20);
    s.feed("500,0.000|FS:3000,0>\n");
    const auto report = s.next();
    REQUIRE(report);
    CHECK(parse_line(*report).status.mpos->y == -12.5);
    // A line of noise far longer than GRBL ever sends: one marker, bounded memory.
    s.feed(std::string(5000, 'x'));
    CHECK(s.pending_bytes() <= kMaxLineBytes);
    s.feed("\nok\n");
    CHECK(s.next() == std::string("<overlong line>"));
    CHECK(parse_line("<overlong line>").kind == Kind::Garbage);
    CHECK(s.next() == std::string("ok"));
    // Binary garbage between replies stays a line of its own.
    s.feed(std::string("\x00\xff\x13garble\nok\n", 13));
    CHECK(parse_line(*s.next()).kind == Kind::Garbage);
    CHECK(s.next() == std::string("ok"));
}
