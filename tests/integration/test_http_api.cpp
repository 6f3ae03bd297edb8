// The HTTP API against a real growth database file and export folder, on a
// free local port, through cpp-httplib's client: statuses, bodies, and
// every kind of bad request.
#include "capwatch/daemon/service/http_api.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/growth_db.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <thread>
#include <httplib.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <fstream>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

using namespace capwatch;
using capwatch::testing::TempDir;
using Catch::Matchers::Contains;
namespace fs = std::filesystem;

namespace {

// Three scans of three mushrooms; mushroom 3 reaches 42 mm and is ready.
void fill(const fs::path& db_file, const fs::path& exports) {
    storage::GrowthDb db = storage::GrowthDb::open(db_file);
    for (int k = 1; k <= 3; ++k) {
        storage::ScanRecord s;
        s.scan_id = storage::scan_id_of(k);
        s.started_at = "2025-03-18T08:" + std::to_string(10 * k) + ":00Z";
        s.finished_at = s.started_at;
        s.started_s = 1742284800.0 + 600.0 * k;
        s.frames = 17;
        s.timing_json = R"({"stitch": 140.5, "segment": 55.0, "total": 260.0})";
        s.pipeline_version = "test";
        s.config_hash = "h";
        s.export_dir = (exports / s.scan_id).string();
        std::vector<storage::ObservationRecord> obs;
        std::vector<storage::MushroomState> states;
        for (int id = 1; id <= 3; ++id) {
            storage::ObservationRecord o;
            o.mushroom_id = id;
            o.x_mm = 100.0 * id - 200.0;
            o.y_mm = 900.0 - 300.0 * id;
            o.diameter_mm = id == 3 ? 38.0 + 2.0 * k : 20.0 + k;
            o.feret_mm = o.diameter_mm + 1;
            o.height_mm = 15;
            o.area_mm2 = 300;
            o.flatness = 0.6;
            obs.push_back(o);
            states.push_back({id, o.diameter_mm >= 40 ? "ready" : "growing"});
        }
        db.store_scan(s, obs, {}, states);
    }
    fs::create_directories(exports / "000003");
    std::ofstream(exports / "000003" / "overlay.jpg", std::ios::binary) << "\xff\xd8\xff fake jpeg";
    std::ofstream(exports / "000003" / "scan.json") << R"({"format": "capwatch-scan/1", "scan_id": "000003"})";
}

struct Api {
    TempDir dir{"api"};
    std::unique_ptr<app::ApiServer> server;
    explicit Api(const std::string& token = {}, double rate = 1000.0) {
        fill(dir / "growth.db", dir / "exports");
        app::ApiOptions o;
        o.port = 0;
        o.token = token;
        o.requests_per_s = rate;
        o.db_file = dir / "growth.db";
        o.export_root = dir / "exports";
        o.status = [] { return nlohmann::ordered_json{{"next_scan_at", "2025-03-18T09:00:00Z"}, {"disk_free_bytes", 1e9}}; };
        server = std::make_unique<app::ApiServer>(o);
        server->start();
    }
    httplib::Client client() const { return httplib::Client("127.0.0.1", server->port()); }
};

nlohmann::json body(const httplib::Result& r) {
    REQUIRE(r);
    return nlohmann::json::parse(r->body);
}

// One GET from the loopback address `from` (127.0.0.0/8 is all this
// machine's), as a second client would send it; its status code.
int get_from(const std::string& from, int port, const std::string& path) {
    const int s = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in src{}, dst{};
    src.sin_family = dst.sin_family = AF_INET;
    ::inet_pton(AF_INET, from.c_str(), &src.sin_addr);
    ::inet_pton(AF_INET, "127.0.0.1", &dst.sin_addr);
    dst.sin_port = htons(static_cast<uint16_t>(port));
    if (::bind(s, reinterpret_cast<sockaddr*>(&src), sizeof src) != 0 ||
        ::connect(s, reinterpret_cast<sockaddr*>(&dst), sizeof dst) != 0) {
        ::close(s);
        return -1;
    }
    const std::string req = "GET " + path + " HTTP/1.1\r\nHost: capwatch\r\nConnection: close\r\n\r\n";
    ::send(s, req.data(), req.size(), MSG_NOSIGNAL);
    char buf[64] = {};
    const ssize_t n = ::recv(s, buf, sizeof buf - 1, MSG_WAITALL);
    ::close(s);
    int code = -1;
    if (n > 12)
        std::sscanf(buf, "HTTP/1.1 %d", &code);
    return code;
}

} // namespace

TEST_CASE("api: the rate limit is per client: a flood from one address leaves another's requests answered",
          "[api][bad-input]") {
    Api api({}, 5.0); // 5 a second, bursts of 10, per address
    int flood_refused = 0;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < 60; ++i)
        flood_refused += get_from("127.0.0.2", api.server->port(), "/api/v1/scans") == 429;
    const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // The flooder is held to its own bucket: the burst, and what refilled
    // while it sent (however slow this machine is today).
    CHECK(60 - flood_refused <= 10 + static_cast<int>(5.0 * took_s) + 1);
    if (took_s < 8.0) // 60 requests in 8 s would all fit the rate: nothing to refuse
        CHECK(flood_refused > 0);
    // Another client, right after, has its own burst: all answered.
    int answered = 0;
    for (int i = 0; i < 8; ++i)
        answered += get_from("127.0.0.3", api.server->port(), "/api/v1/scans") == 200;
    CHECK(answered == 8);
}

TEST_CASE("api: /healthz answers within 1 s while 200 half-open connections are held (slowloris)",
          "[api][bad-input]") {
    Api api;
    // Each sends the start of a request and never the rest.
    std::vector<int> held;
    for (int i = 0; i < 200; ++i) {
        const int s = ::socket(AF_INET, SOCK_STREAM, 0);
        sockaddr_in src{}, dst{};
        src.sin_family = dst.sin_family = AF_INET;
        ::inet_pton(AF_INET, "127.0.0.4", &src.sin_addr);
        ::inet_pton(AF_INET, "127.0.0.1", &dst.sin_addr);
        dst.sin_port = htons(static_cast<uint16_t>(api.server->port()));
        REQUIRE(::bind(s, reinterpret_cast<sockaddr*>(&src), sizeof src) == 0);
        REQUIRE(::connect(s, reinterpret_cast<sockaddr*>(&dst), sizeof dst) == 0);
        const std::string start = "GET /api/v1/scans HTTP/1.1\r\nHost: capwatch\r\n";
        ::send(s, start.data(), start.size(), MSG_NOSIGNAL);
        held.push_back(s);
    }
    // Once the server has taken in the 200 (on a slow machine or a
    // sanitizer build that takes longer than any fixed pause), a health
    // check must not wait behind them.
    REQUIRE(get_from("127.0.0.5", api.server->port(), "/healthz") == 200);
    for (int k = 0; k < 3; ++k) {
        const auto t0 = std::chrono::steady_clock::now();
        CHECK(get_from("127.0.0.5", api.server->port(), "/healthz") == 200);
        const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        CHECK(took_s < 1.0);
    }
    for (const int s : held)
        ::close(s);
}

TEST_CASE("api: status, scans, mushrooms, history, harvest and metrics answer from the database", "[api]") {
    Api api;
    auto c = api.client();
    CHECK(c.Get("/healthz")->body == "ok\n");

    auto status = c.Get("/api/v1/status");
    REQUIRE(status->status == 200);
    const auto st = body(status);
    CHECK(st["last_scan"]["scan_id"] == "000003");
    CHECK(st["next_scan_at"] == "2025-03-18T09:00:00Z");
    CHECK(st.contains("version"));

    const auto scans = body(c.Get("/api/v1/scans?limit=2"));
    REQUIRE(scans.size() == 2);
    CHECK(scans[0]["scan_id"] == "000003"); // newest first
    CHECK(scans[0]["links"]["overlay"] == "/api/v1/scans/000003/overlay.jpg");
    const auto older = body(c.Get("/api/v1/scans?before=000002"));
    REQUIRE(older.size() == 1);
    CHECK(older[0]["scan_id"] == "000001");
    CHECK(body(c.Get("/api/v1/scans/000002"))["mushrooms"] == 3);

    auto overlay = c.Get("/api/v1/scans/000003/overlay.jpg");
    REQUIRE(overlay->status == 200);
    CHECK(overlay->get_header_value("Content-Type") == "image/jpeg");
    CHECK(overlay->body.rfind("\xff\xd8\xff", 0) == 0);
    auto exported = c.Get("/api/v1/scans/000003/scan.json");
    REQUIRE(exported->status == 200);
    CHECK(exported->get_header_value("Content-Type") == "application/json");
    CHECK(nlohmann::json::parse(exported->body)["format"] == "capwatch-scan/1");
    CHECK(scans[0]["links"]["export"] == "/api/v1/scans/000003/scan.json");

    // The page: one static document that fetches the API (tests/web checks it in Chromium).
    auto page = c.Get("/");
    REQUIRE(page->status == 200);
    CHECK(page->get_header_value("Content-Type") == "text/html; charset=utf-8");
    CHECK_THAT(page->body, Contains("/api/v1/harvest") && Contains("</html>"));

    const auto ready = body(c.Get("/api/v1/mushrooms?state=ready"));
    REQUIRE(ready.size() == 1);
    CHECK(ready[0]["id"] == 3);
    CHECK(body(c.Get("/api/v1/mushrooms")).size() == 3);
    // Paged by id, with a Link to the next page when one is full.
    auto paged = c.Get("/api/v1/mushrooms?limit=2");
    const auto first_two = body(paged);
    REQUIRE(first_two.size() == 2);
    CHECK(first_two[1]["id"] == 2);
    CHECK(paged->get_header_value("Link") == "</api/v1/mushrooms?after=2&limit=2>; rel=\"next\"");
    const auto rest = body(c.Get("/api/v1/mushrooms?after=2&limit=2"));
    REQUIRE(rest.size() == 1);
    CHECK(rest[0]["id"] == 3);
    CHECK(body(c.Get("/api/v1/mushrooms?state=growing&after=1")).size() == 1);
    const auto one = body(c.Get("/api/v1/mushrooms/3"));
    CHECK(one["diameter_mm"] == Approx(44.0));
    CHECK(one["history"] == "/api/v1/mushrooms/3/history");
    const auto hist = body(c.Get("/api/v1/mushrooms/3/history"));
    REQUIRE(hist["observations"].size() == 3);
    CHECK(hist["growth_mm_per_h"].get<double>() == Approx(12.0).margin(0.1)); // 2 mm per 10 min
    auto csv = c.Get("/api/v1/mushrooms/3/history?format=csv");
    CHECK(csv->get_header_value("Content-Type") == "text/csv");
    CHECK(csv->body.rfind("scan_id,started_at,x_mm", 0) == 0);
    CHECK(std::count(csv->body.begin(), csv->body.end(), '\n') == 4);

    const auto harvest = body(c.Get("/api/v1/harvest"));
    REQUIRE(harvest["ready"].size() == 1);
    CHECK(harvest["ready"][0]["x_mm"] == Approx(100.0));
    CHECK(harvest["ready"][0]["y_mm"] == Approx(0.0));

    const auto metrics = c.Get("/metrics")->body;
    CHECK_THAT(metrics, Contains("capwatch_scans_total{status=\"ok\"} 3"));
    CHECK_THAT(metrics, Contains("capwatch_mushrooms{state=\"ready\"} 1"));
    CHECK_THAT(metrics, Contains("capwatch_last_scan_stage_ms{stage=\"stitch\"} 140.5"));
    CHECK_THAT(metrics, Contains("capwatch_disk_free_bytes"));
}

TEST_CASE("api: malformed paths and parameters get 4xx with the reason, nothing escapes the exports", "[api][bad-input]") {
    Api api;
    auto c = api.client();
    const std::pair<const char*, int> cases[] = {
        {"/api/v1/mushrooms/abc", 400},
        {"/api/v1/mushrooms/-3", 400},
        {"/api/v1/mushrooms/999", 404},
        {"/api/v1/mushrooms/999/history", 404},
        {"/api/v1/mushrooms/3/history?format=xml", 400},
        {"/api/v1/mushrooms?state=eaten", 400},
        {"/api/v1/scans?limit=-1", 400},
        {"/api/v1/mushrooms?limit=0", 400},
        {"/api/v1/mushrooms?limit=99999", 400},
        {"/api/v1/mushrooms?after=abc", 400},
        {"/api/v1/scans?limit=99999999", 400},
        {"/api/v1/scans?limit=ten", 400},
        {"/api/v1/scans?before=../x", 400},
        {"/api/v1/scans/000009", 404},
        {"/api/v1/scans/abc", 400},
        {"/api/v1/scans/000003/passwd", 404},
        {"/api/v1/scans/000001/overlay.jpg", 404},           // no export of that scan
        {"/api/v1/scans/000003/..%2F..%2Fgrowth.db", 404},
        {"/api/v1/scans/..%2F..%2F/overlay.jpg", 404},         // decoded to more segments: no route
        {"/api/v1/nothing", 404},
    };
    for (const auto& [path, code] : cases) {
        auto r = c.Get(path);
        INFO(path);
        REQUIRE(r);
        CHECK(r->status == code);
        if (code != 404 || std::string(path) != "/api/v1/nothing")
            CHECK_FALSE(nlohmann::json::parse(r->body)["error"].get<std::string>().empty());
    }
    CHECK_THAT(c.Get("/api/v1/mushrooms/abc")->body, Contains("'abc'"));
    auto post = c.Post("/api/v1/mushrooms", "{}", "application/json");
    REQUIRE(post);
    CHECK(post->status == 405);
    // An oversized request is refused, not read.
    auto big = c.Post("/api/v1/scans", std::string(100000, 'x'), "text/plain");
    REQUIRE(big);
    CHECK(big->status == 413);
}

TEST_CASE("api: a bearer token when one is set, 429 past the rate, a port in use named", "[api][bad-input]") {
    {
        Api api("s3cret");
        auto c = api.client();
        auto none = c.Get("/api/v1/status");
        REQUIRE(none);
        CHECK(none->status == 401);
        CHECK(none->get_header_value("WWW-Authenticate") == "Bearer");
        c.set_bearer_token_auth("wrong");
        CHECK(c.Get("/api/v1/status")->status == 401);
        c.set_bearer_token_auth("s3cret");
        CHECK(c.Get("/api/v1/status")->status == 200);
        CHECK(api.client().Get("/healthz")->status == 200); // health checks need no token
        CHECK(api.client().Get("/")->status == 200);        // nor the page, which asks for it
        CHECK(api.client().Get("/api/v1/scans/000003/scan.json")->status == 401);
    }
    {
        Api api({}, 2.0); // bursts of 4
        auto c = api.client();
        int refused = 0;
        for (int i = 0; i < 10; ++i)
            refused += c.Get("/api/v1/scans")->status == 429;
        CHECK(refused >= 5);
    }
    Api first;
    CHECK(app::constant_time_equal("Bearer s3cret", "Bearer s3cret"));
    CHECK_FALSE(app::constant_time_equal("Bearer s3cres", "Bearer s3cret"));
    CHECK_FALSE(app::constant_time_equal("Bearer s3cre", "Bearer s3cret"));   // a prefix
    CHECK_FALSE(app::constant_time_equal("Bearer s3cretX", "Bearer s3cret")); // longer
    CHECK_FALSE(app::constant_time_equal("", "Bearer s3cret"));
    app::ApiOptions o;
    o.port = first.server->port();
    o.db_file = first.dir / "growth.db";
    app::ApiServer second(o);
    CHECK_THROWS_WITH(second.start(), Contains("127.0.0.1:" + std::to_string(o.port)) && Contains("in use"));
}
